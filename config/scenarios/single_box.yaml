# Thesis section 3.1.1 (Figs. 2.1, 3.5): one white box on a dark background, seen from nadir.
name: single_box
description: >-
  One bright box on dark grass seen from straight above (thesis ch. 3.1.1, Figs. 2.1 and 3.5):
  the single-target case of eq. 3.1. Four frames as the UAV drifts east at 2 m/s.
seed: 1
frames: 4
ground:
  material: grass
  variation: 0.035
targets:
  - {class: box, position: [0, 0], yaw_deg: 25}
uavs:
  - name: uav1
    # 320x240, 50 degrees: f = 343 px; at 30 m the 2 m box is about 24 px across.
    camera: {width: 320, height: 240, hfov_deg: 50, rate_hz: 1, heading_deg: 0}
    trajectory: {type: straight, start: [-3, -1], heading_deg: 90, speed: 2.0, altitude: 30}
