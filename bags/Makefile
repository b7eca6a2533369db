# Sample bags of the thesis scenarios, rendered by `atr simulate` (deterministic: the same
# scenario and seed give the same bytes).
#
#   make -C bags            the small samples kept in the repository (a few hundred kB each)
#   make -C bags swarm3.mcap   the three-UAV swarm (90 frames of 640x480, about 20 MB; not kept)
#   make -C bags images     the docs/img/*.png frames shown in docs/scenarios.md
#   make -C bags clean      remove every generated bag
#
# Each scenario file sets its own seed; SEED=N overrides it for all of them.

ATR ?= ../.venv/bin/atr
PYTHON ?= ../.venv/bin/python
SCENARIOS := ../config/scenarios
SEED_ARG := $(if $(SEED),--seed $(SEED),)

SAMPLES := ci_small single_box boxes_stripe spheres_truck tank_tree ch5_four_frames dark_targets
IMAGES := $(SAMPLES:%=../docs/img/%.png) ../docs/img/swarm3.png ../docs/img/swarm3_truth.png

.PHONY: all images clean
all: $(SAMPLES:%=%.mcap)

%.mcap: $(SCENARIOS)/%.yaml
	$(ATR) simulate $< -o $@ --quiet $(SEED_ARG)

images: $(IMAGES)

../docs/img/ch5_four_frames.png: $(SCENARIOS)/ch5_four_frames.yaml
	$(PYTHON) -m atr_ros.sim.preview $< -o $@ --frames 0 1 2 3 $(SEED_ARG)

../docs/img/swarm3.png: $(SCENARIOS)/swarm3.yaml
	$(PYTHON) -m atr_ros.sim.preview $< -o $@ --frames 27 --scale 0.5 $(SEED_ARG)

../docs/img/swarm3_truth.png: $(SCENARIOS)/swarm3.yaml
	$(PYTHON) -m atr_ros.sim.preview $< -o $@ --frames 27 --uav uav3 --annotate $(SEED_ARG)

../docs/img/%.png: $(SCENARIOS)/%.yaml
	$(PYTHON) -m atr_ros.sim.preview $< -o $@ --frames 0 $(SEED_ARG)

clean:
	rm -f $(SAMPLES:%=%.mcap) swarm3.mcap
