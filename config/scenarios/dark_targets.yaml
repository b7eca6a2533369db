# The thesis' future-work case (section 6.2): dark targets on light ground, at low contrast.
name: dark_targets
description: >-
  Dark targets on light sand and concrete at a lower contrast (thesis section 6.2, future
  work): a box, a sphere and a tractor, one with camouflage; for `polarity: dark` detectors.
seed: 6
frames: 3
ground:
  material: sand
  patches: {material: concrete, coverage: 0.4, patch_scale_m: 20}
appearance: {polarity: dark, contrast: 0.45}
targets:
  - {class: box, position: [-5, 2], yaw_deg: 10}
  - {class: sphere, position: [4, -3]}
  - {class: tractor, position: [5, 5], yaw_deg: 200, camouflage: 0.4}
trees:
  - {position: [-10, -6], radius: 2.0, height: 6, albedo: 0.15}
uavs:
  - name: uav1
    camera: {width: 320, height: 240, hfov_deg: 50, rate_hz: 1, heading_deg: 0}
    trajectory: {type: straight, start: [-1, 0], heading_deg: 90, speed: 1.0, altitude: 30}
