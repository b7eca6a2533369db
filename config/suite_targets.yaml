# The robustness suite's classes (atr suite, docs/suite.md): the classes outsiders test the
# detector with, and no thresholds, so the detector runs on its own defaults (or a params file's).
# List order gives class_id.
targets:
  - name: box
    shape: box
    size: [2.0, 2.0, 1.0]
  - name: sphere
    shape: sphere
    radius: 0.8
  - name: cylinder
    shape: cylinder
    radius: 0.7
    height: 1.2
