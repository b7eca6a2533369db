# Tiny scene for the tests: two UAVs, three frames each, 160x120 pixels.
# A box in the open, a sphere partly under a tree, a runway edge stripe and a building.
name: ci_small
description: >-
  Test fixture: a box in the open and a sphere half under a tree canopy next to a runway,
  seen by a nadir UAV and an oblique one (160x120, three frames each).
seed: 7
frames: 3
ground:
  material: grass
runways:
  - {center: [0, -9], length: 80, width: 8, heading_deg: 90}
targets:
  - {class: box, position: [-2.0, 0.5], yaw_deg: 20}
  - {class: sphere, position: [3.0, 1.0]}
trees:
  - {position: [3.9, 1.5], radius: 1.8, height: 5.0}
buildings:
  - {position: [-9.0, 6.0], size: [6, 4, 3], yaw_deg: 10}
sensor: {noise_std: 0.01, blur_sigma_px: 0.5}
uavs:
  - name: uav1
    camera: {width: 160, height: 120, hfov_deg: 60, rate_hz: 2}
    trajectory: {type: straight, start: [-1, 0], heading_deg: 90, speed: 1.0, altitude: 15}
  - name: uav2
    camera: {width: 160, height: 120, hfov_deg: 60, rate_hz: 2, depression_deg: 55}
    trajectory: {type: straight, start: [0, -14], heading_deg: 0, speed: 1.0, altitude: 16}
    pose_noise: {position_std_m: 0.3, attitude_std_deg: 0.2}
    time_offset_s: 0.1
