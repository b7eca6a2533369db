# Thesis section 3.1.2 (Figs. 3.7, 3.8): an unknown number of boxes beside runway markings.
# The threshold "piano keys" (4 m wide here, 30 m long, wider than a box) pass the first
# threshold as a 2 m box would; the second metric (bright outside the template) removes them.
name: boxes_stripe
description: >-
  Two to four bright boxes (a random number) on grass and asphalt beside the threshold
  markings of a runway (thesis Figs. 3.7/3.8): the stripes pass T1, the second metric removes
  them. Nadir view, four frames.
seed: 2
frames: 4
ground:
  material: grass
  patches: {material: soil, coverage: 0.25, patch_scale_m: 30}
runways:
  # ends at x = 16 m; its threshold keys cover x in [-20, 10], y in [-12, 0]
  - {center: [-84, -6], length: 200, width: 18, heading_deg: 90, key_width: 4.0}
targets:
  - {class: box, position: [13.0, -8.0], yaw_deg: 0}     # on the asphalt past the keys
  - {class: box, count: [1, 3], area: [-13, 4.5, 13, 10]}  # on the grass north of the runway
uavs:
  - name: uav1
    # f = 343 px; at 35 m a 2 m box is about 20 px, a key 39 px wide.
    camera: {width: 320, height: 240, hfov_deg: 50, rate_hz: 1, heading_deg: 0}
    trajectory: {type: straight, start: [-3, 0], heading_deg: 90, speed: 2.0, altitude: 35}
