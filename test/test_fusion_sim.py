"""Fusion on simulated bags through the real detector: the thesis' chapter 5 scenario through
`atr simulate` + `atr detect` + `atr fuse` with every method, and the three-UAV swarm, where the
fused picture must beat every single UAV (higher Pd at equal or fewer false alarms per frame)."""
from __future__ import annotations

import os

import numpy as np
import pytest
import yaml
from test_fusion_helpers import load_truth, nearest, pd_fa, single_vs_fused

from atr_ros.core.fusion import FusionParams
from atr_ros.core.models import load_targets
from atr_ros.sim.cli import main as simulate_main
from atr_ros.tools import fuse
from atr_ros.tools.detect import main as detect_main
from atr_ros.tools.fuse import load_detection_frames

CH5 = "config/scenarios/ch5_four_frames.yaml"
SWARM = "config/scenarios/swarm3.yaml"

#: Opt-in: these run the real simulator and detector on the full scenarios (minutes of CPU on
#: this machine, and they need the detector to find the scenarios' targets). Run them with
#: ATR_FUSION_INTEGRATION=1 .venv/bin/python -m pytest -q -s test/test_fusion_sim.py
pytestmark = pytest.mark.skipif(os.environ.get("ATR_FUSION_INTEGRATION") != "1",
                                reason="integration run on the full scenarios: set ATR_FUSION_INTEGRATION=1")


def simulate_and_detect(tmp, scenario, name):
    sim, det = tmp / f"{name}.mcap", tmp / f"{name}_det.mcap"
    assert simulate_main([scenario, "-o", str(sim), "--quiet"]) == 0
    assert detect_main([str(sim), "-o", str(det), "--quiet"]) == 0
    return str(sim), str(det)


@pytest.fixture(scope="module")
def ch5(tmp_path_factory):
    return simulate_and_detect(tmp_path_factory.mktemp("ch5"), CH5, "ch5")


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    return simulate_and_detect(tmp_path_factory.mktemp("swarm"), SWARM, "swarm3")


@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_ch5_simulated_box_gone_spheres_remain(ch5, tmp_path, method, capsys):
    sim, det = ch5
    truth, scenario = load_truth(sim)
    models = load_targets("config/targets.yaml")
    box = yaml.safe_load(open(CH5))["distractors"][0]["position"]
    gate = 0.5 * models[1].longer_side + 1.0            # the evaluation's gate for a sphere
    # single frames: what each image alone declares
    frames = load_detection_frames([det], FusionParams())
    per_frame = []
    for f in frames:
        dec = f.records[f.records["declared"] == 1]
        per_frame.append((len(dec), nearest(dec, *box)[0] <= gate))
    out = tmp_path / "fused.mcap"
    assert fuse.main([det, "-o", str(out), "--method", method, "--quiet"]) == 0
    from test_fusion_offline import read_fused
    final = read_fused(out)[-1][1]
    dec = final[final["declared"] == 1]
    print(f"\n{method}: single frames declare {[n for n, _ in per_frame]} (box among them: "
          f"{[b for _, b in per_frame]}); fused declares {len(dec)}")
    for t in scenario:
        assert nearest(dec, float(t["x"]), float(t["y"]))[0] <= gate, f"sphere at ({t['x']}, {t['y']}) lost"
    assert nearest(dec, *box)[0] > gate, "the box false alarm survived the fusion"
    assert len(dec) == len(scenario)


def test_swarm_fused_beats_every_single_uav(swarm, capsys):
    sim, det = swarm
    truth, _ = load_truth(sim)
    models = load_targets("config/targets.yaml")
    frames = load_detection_frames([det], FusionParams())
    res = single_vs_fused(frames, truth, models, FusionParams())
    assert sorted(res) == ["/uav1", "/uav2", "/uav3"]
    lines = []
    for ns, r in sorted(res.items()):
        (pd_s, fa_s), (pd_f, fa_f) = pd_fa(r["single"]), pd_fa(r["fused"])
        lines.append(f"{ns}: single Pd {pd_s:.3f} FA/frame {fa_s:.3f} | fused Pd {pd_f:.3f} FA/frame {fa_f:.3f} "
                     f"({r['single'][3]} frames, {r['single'][1]} present)")
    print("\n" + "\n".join(lines))
    for ns, r in res.items():
        (pd_s, fa_s), (pd_f, fa_f) = pd_fa(r["single"]), pd_fa(r["fused"])
        assert pd_f > pd_s and fa_f <= fa_s, lines
    total = [sum(r[k][i] for r in res.values()) for k in ("single", "fused") for i in range(4)]
    assert total[4] / total[5] > total[0] / total[1]
    assert np.isfinite(total).all()
