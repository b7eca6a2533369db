# The detector's robustness suite: `atr suite` (docs/suite.md).
#
# Each condition is a randomised scenario generator (atr_ros/sim/conditions.py); each seed draws
# one scene and a short flight of `frames_per_seed` frames over it.
#
# TUNING seeds are for choosing things: thresholds, parameters, statistics, training the Haar
# cascade. EVALUATION seeds are for reporting only. Never look at evaluation results to choose
# anything (a threshold, a parameter, a variant, when to stop tuning): once they have influenced a
# choice they no longer measure how the detector does on scenes it was not tuned on. If they have
# been used that way, draw a new evaluation list and say so.

targets_file: suite_targets.yaml      # box, sphere, cylinder; no thresholds (beside this file, then config/)
frames_per_seed: 2                    # 32 seeds x 2 frames = 64 frames per condition and split
conditions: [thesis, oblique, cluttered, dark, textured]
image: {width: 640, height: 480}      # focal length 500-540 px at 640 wide, scaled with the width

# The diagnostic run `probe`: the default parameters with every class's thresholds lowered to
# these, so the detector records the z1 and z2 it computes at targets the other runs miss.
probe: {t1: 0.3, t2: 0.0}

# The soft-score comparators (single statistic S, OpenCV matchTemplate) run through atr evaluate
# with these detector parameters (the detector's params-file names; search bands, templates,
# clustering and polarity). Polarity both: they have no notion of the targets' polarity, so they
# look for bright and dark targets alike, as the dark condition needs.
comparators:
  params: {polarity: both}

# `atr suite --train-haar`: `atr train-baseline` options for the chapter 4 cascade, trained on the
# tuning seeds' frames of the conditions run.
haar:
  window: 12                # targets are 8-50 px across: a 12 px window (crop 1.25 x size) reaches 10 px
  stages: 20
  max_false_alarms_per_frame: 1.0   # add stages until the cascade declares at most 1 false alarm per tuning frame
  min_hit_rate: 0.99
  max_weak: 50
  features: 2000
  augment: 4

splits:
  tuning: [1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011, 1012,
           1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023, 1024,
           1025, 1026, 1027, 1028, 1029, 1030, 1031, 1032]
  # For reporting only; see the top of this file.
  evaluation: [7301, 7302, 7303, 7304, 7305, 7306, 7307, 7308, 7309, 7310, 7311, 7312,
               7313, 7314, 7315, 7316, 7317, 7318, 7319, 7320, 7321, 7322, 7323, 7324,
               7325, 7326, 7327, 7328, 7329, 7330, 7331, 7332]
