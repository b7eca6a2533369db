# Thesis chapter 5 (Figs. 5.1-5.8): four frames from one UAV flying left to right at constant
# altitude and speed, each image displaced by a quarter of the image width (D = W/4).
# Three spheres (the objects of interest) and a similar box (not a target: a distractor,
# absent from the ground truth); sphere "c" is partly hidden by a tree.
name: ch5_four_frames
description: >-
  Chapter 5's multi-frame case: a UAV flies east at 25 m with the camera's top to the north,
  so the scene moves right to left by a quarter of the image width (7.22 m, 80 px) per frame.
  Three spheres, one of them half under a tree, and a box of about a sphere's size that is
  not a target.
seed: 5
frames: 4
ground:
  material: grass
  variation: 0.04
targets:
  - {class: sphere, position: [-6.0, 5.0]}     # a
  - {class: sphere, position: [2.0, -4.0]}     # b
  - {class: sphere, position: [8.0, 3.5]}      # c: partly under the tree
distractors:
  - model: {shape: box, size: [1.6, 1.6, 1.2]}
    position: [-1.0, 3.0]
    yaw_deg: 15
trees:
  - {position: [8.1, 4.9], radius: 2.0, height: 5.5}
lighting: {sun_elevation_deg: 65}
uavs:
  - name: uav1
    # 320 px, 60 degrees: footprint 2 * 25 * tan(30) = 28.87 m wide; a quarter is 7.217 m,
    # flown in one frame period (1 s). A sphere is about 19 px across.
    camera: {width: 320, height: 240, hfov_deg: 60, rate_hz: 1, heading_deg: 0}
    trajectory: {type: straight, start: [-10.825, 0], heading_deg: 90, speed: 7.2169, altitude: 25}
