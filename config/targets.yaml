# Target classes the detector searches for; list order gives class_id (see README, "Targets file").
# Thresholds are on the normalised metrics z1 (bright inside the template) and z2 (no bright
# pixels outside it), both in [0, 1] with 1 = best; a class without them gets the detector's
# default_t1 / default_t2 (config/detector.yaml). The sphere's lower t1: its Lambertian shading
# leaves the mean brightness inside its disk at ~0.55-0.8, below a lit box top's.
targets:
  - name: box
    shape: box
    size: [2.0, 2.0, 1.0]
  - name: sphere
    shape: sphere
    radius: 0.8
    thresholds: {t1: 0.50, t2: 0.80}
  - name: truck
    shape: truck
  - name: tank
    shape: tank
  - name: tractor
    shape: tractor
