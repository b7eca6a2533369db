# Target classes the detector searches for; list order gives class_id (see README, "Targets file").
# Optional per-class `thresholds: {t1: ..., t2: ...}` are on the normalised metrics z1 (the
# silhouette fits) and z2 (the surround is free of target-like structure), both in [0, 1] with
# 1 = best; a class without them gets the detector's default_t1 / default_t2 (config/detector.yaml).
targets:
  - name: box
    shape: box
    size: [2.0, 2.0, 1.0]
  - name: sphere
    shape: sphere
    radius: 0.8
  - name: truck
    shape: truck
  - name: tank
    shape: tank
  - name: tractor
    shape: tractor
