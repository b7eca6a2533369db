# Thesis Figs. 3.13-3.15 and 4.4: a tank, and a tree that the detector takes for one.
name: tank_tree
description: >-
  A bright tank on grass among dark trees; a pair of trees with light, sunlit crowns makes a
  blob of about the tank's size and is the false alarm of thesis Figs. 3.15 and 4.4. Oblique
  view (65 degrees), four frames.
seed: 4
frames: 4
ground:
  material: grass
  patches: {material: soil, coverage: 0.3, patch_scale_m: 35}
targets:
  - {class: tank, position: [0, 0], yaw_deg: 60}
trees:
  - {position: [10, 5], radius: 2.0, height: 5.5, albedo: 0.95}    # the false alarm: two light
  - {position: [13.4, 6.2], radius: 2.0, height: 5.5, albedo: 0.95} # crowns side by side
  - {position: [-13, 8], radius: 3.0, height: 8}
  - {position: [-6, 13], radius: 2.2, height: 6}
  - {position: [14, -8], shape: cone, radius: 2.0, height: 8}
  - {count: 4, area: [-25, 15, 25, 30], radius: [1.8, 3.0], height: [5, 9]}
uavs:
  - name: uav1
    # f = 343 px; at about 50 m slant range the 7 m tank is about 48 px long.
    camera: {width: 320, height: 240, hfov_deg: 50, rate_hz: 1, depression_deg: 65, heading_deg: 0}
    trajectory: {type: straight, start: [-2, -22], heading_deg: 90, speed: 1.5, altitude: 45}
