# Target classes the detector searches for; list order gives class_id (see README, "Targets file").
# Thresholds are on the normalised metrics z1 (bright inside the template) and z2 (no bright
# pixels outside it), both in [0, 1] with 1 = best; omit them to use the detector's defaults.
targets:
  - name: box
    shape: box
    size: [2.0, 2.0, 1.0]
    thresholds: {t1: 0.80, t2: 0.70}
  - name: sphere
    shape: sphere
    radius: 0.8
    thresholds: {t1: 0.80, t2: 0.70}
  - name: truck
    shape: truck
    thresholds: {t1: 0.80, t2: 0.70}
  - name: tank
    shape: tank
    thresholds: {t1: 0.80, t2: 0.70}
  - name: tractor
    shape: tractor
    thresholds: {t1: 0.80, t2: 0.70}
