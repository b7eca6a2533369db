# Three UAVs over a field with several targets of every class and the usual distractors:
# a runway with markings, trees, bright buildings, and shipping containers (larger than any
# target class's template). Ten seconds at 3 Hz per UAV.
name: swarm3
description: >-
  Three UAVs (a straight pass, a lawnmower survey and an orbit) for ten seconds at 3 Hz over
  a 140 m field with ten targets of all five classes (one camouflaged), thirty trees, three
  buildings, two containers and a runway; noisy poses and a drifting, flickering sun.
seed: 11
duration_s: 10
ground:
  material: grass
  patches: {material: soil, coverage: 0.3, patch_scale_m: 40}
runways:
  - {center: [0, -52], length: 320, width: 30, heading_deg: 90}
targets:
  - {class: box, count: 2, area: [-60, -30, 60, 60]}
  - {class: sphere, count: 3, area: [-60, -30, 60, 60]}
  - {class: truck, count: 2, area: [-60, -30, 60, 60]}
  - {class: tank, count: 1, area: [-60, -30, 60, 60]}
  - {class: tank, position: [5, 10], yaw_deg: 130, camouflage: 0.35}
  - {class: tractor, count: 1, area: [-60, -30, 60, 60]}
distractors:
  - model: {shape: box, size: [6.0, 2.5, 2.6]}
    count: 2
    area: [-60, -30, 60, 60]
    albedo: 0.7
trees:
  - {count: 30, area: [-70, -30, 70, 70], radius: [1.5, 3.2], height: [5, 10]}
  - {count: 4, area: [-70, -30, 70, 70], shape: cone, radius: [1.5, 2.2], height: [6, 9]}
buildings:
  - {count: 3, area: [-70, 30, 70, 70], size: [[12, 20], [9, 14], [5, 9]]}
appearance: {polarity: bright, contrast: 0.6}
lighting:
  sun_azimuth_deg: 150
  sun_elevation_deg: 50
  flicker_std: 0.03
  drift: {azimuth_deg_per_s: 1.0}
sensor: {noise_std: 0.012, blur_sigma_px: 0.7}
uavs:
  - name: uav1
    camera: {width: 640, height: 480, hfov_deg: 60, rate_hz: 3}
    trajectory: {type: straight, start: [-65, 15], heading_deg: 90, speed: 12, altitude: 60}
    pose_noise: {position_std_m: 0.5, attitude_std_deg: 0.3}
  - name: uav2
    camera: {width: 640, height: 480, hfov_deg: 60, rate_hz: 3, yaw_offset_deg: 0}
    trajectory: {type: lawnmower, origin: [-50, -25], heading_deg: 0, leg_length: 70, spacing: 40,
                 legs: 3, speed: 14, altitude: 55}
    pose_noise: {position_std_m: 0.5, attitude_std_deg: 0.3}
    time_offset_s: 0.11
  - name: uav3
    # narrower lens: the orbit sees the field from about 90 m slant range
    camera: {width: 640, height: 480, hfov_deg: 45, rate_hz: 3}
    trajectory: {type: orbit, center: [0, 15], radius: 55, altitude: 70, speed: 14}
    pose_noise: {position_std_m: 0.5, attitude_std_deg: 0.3}
    time_offset_s: 0.22
