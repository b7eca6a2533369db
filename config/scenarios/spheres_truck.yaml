# Thesis section 3.2 (Fig. 3.9): two target classes in one image, three spheres and a truck.
name: spheres_truck
description: >-
  Three bright spheres (class sphere) and a truck (class truck) on dark ground, seen
  obliquely (thesis Fig. 3.9): the multi-class detector of section 3.2. Four frames.
seed: 3
frames: 4
ground:
  material: soil
  albedo: 0.2
  patches: {material: grass, coverage: 0.4, patch_scale_m: 25}
targets:
  - {class: sphere, position: [-8, 4]}
  - {class: sphere, position: [-2, -5]}
  - {class: sphere, position: [7, 6]}
  - {class: truck, position: [3, -1], yaw_deg: 35}
trees:
  - {position: [-14, 12], radius: 2.5, height: 7}
lighting: {sun_elevation_deg: 65}   # a high sun: the spheres' shaded limbs stay small
uavs:
  - name: uav1
    # f = 386 px; from about 41 m a sphere is ~15 px, the 7 m truck ~70 px.
    camera: {width: 320, height: 240, hfov_deg: 45, rate_hz: 1, depression_deg: 75, heading_deg: 0}
    trajectory: {type: straight, start: [-2, -11], heading_deg: 90, speed: 1.5, altitude: 40}
