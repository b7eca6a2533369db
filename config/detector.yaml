# Parameters of the detector node (ROS 2 params-file layout). Run it with
#   detector --ros-args -r __ns:=/uav1 --params-file config/detector.yaml
# and use the same file offline: atr detect BAG -o OUT.mcap --params config/detector.yaml
# Every parameter is declared with a description and range (see docs/detector.md); the ones
# marked "run time" can be changed on a running node, a bad value is refused with the reason.
/**:
  ros__parameters:
    targets_file: ""            # empty: the installed config/targets.yaml (list order = class_id)
    statistic: contrast         # contrast (contrast-invariant, default) or thesis (eqs. 3.2-3.3 exactly)
    dark_t2_allowance: 0.25     # run time; dark-polarity candidates are declared with T2 lowered by this (their cast shadow is in their surround)
    false_alarm_budget: 0.05    # run time; expected false alarms per frame the decision may make (0: thresholds alone)
    min_surround_inside: 0.5    # run time; a candidate cut by the image border is declared with this much of its surround seen
    class_temperature: 0.01     # run time; a candidate another class fits about as well is unsure of its class: score x posterior (0: off)
    dark_class_temperature: 0.01  # run time; the same for dark-polarity candidates (their shadow joins them: less sure evidence)
    cast_shadow_factor: 0.2     # run time; a dark candidate beside a stronger bright one is its shadow: score x this, not declared (1: off)
    shading_weight: 0.7         # run time; a class's evidence at a contested place: z1 + this x its shaded surface's fit (0: z1 alone)
    outline_search: false       # run time; also find silhouette outlines along the image's edges where the region search has nothing (costs about 1.5x per frame)
    outline_t: 0.75             # run time; an outline candidate is declared at this outline match
    rival_fits: true            # run time; every class is fitted at every declared place, whatever its T1, and competes for it within 0.15 of the declaring class's z1
    a: 0.7                      # run time; weight of z1 in the dual statistic a*z1 + (1-a)*z2 (eq. 2.4)
    azimuth_step_deg: 10.0      # template bank azimuth step, degrees
    polarity: both              # run time; bright (targets on dark ground), dark, or both
    search_mode: fast           # run time; fast (ROI pre-screen, thesis 3.3) or exhaustive
    binarize_threshold: 0.5     # run time; T of the thresholding X-bar(T) in the second metric
    max_range: 500.0            # run time; metres of slant range, farther ground is not searched
    ground_height: 0.0          # run time; the ground plane z = ground_height (world frame)
    max_pose_age: 0.1           # run time; seconds between an image's stamp and a usable pose
    pose_wait: 0.1              # run time; seconds a frame waits for the pose of its stamp
    prepare_idle: 1.0           # run time; after this long without an image, new poses' views are prepared (0: never)
    publish_annotated: false    # run time; publish atr/annotated
    world_frame: map
    camera_mount: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # body->optical [x, y, z, roll, pitch, yaw]; zeros: pose is the optical frame
    band_tolerance: 0.1         # run time; template scale spread within one range band
    min_band_rows: 8            # run time
    view_tolerance_deg: 15.0    # run time; ray direction spread within one search tile (template perspective)
    min_tile_px: 32             # run time; smallest search tile side, pixels
    template_margin: 0.2        # run time; background ring of the second metric's window, fraction of the mean side
    cluster_factor: 0.5         # run time; one target per cluster_factor * (J + K) pixels (thesis: 1.0)
    default_t1: 0.7             # T1 on z1 for classes the targets file gives no thresholds (with the
                                # contrast statistic: how well the silhouette fits, a correlation)
    default_t2: 0.85            # T2 on z2 for those classes (clutter at T1 mostly has z2 below it: docs/suite.md)
    nominal_altitude: 0.0       # run time; without a pose, search as from nadir at this height (0: skip such frames)
    competition: fit            # run time; how overlapping classes are ranked: fit (z1), score or raw (eq. 3.1)
    threads: 0                  # worker threads for a frame (the classes side by side); 0: one per CPU
    view_cache_size: 64         # views whose templates are kept (about 13-14 MiB each with five classes: README "Memory")
    diagnostics_period: 1.0     # seconds between /diagnostics messages (graded over 5 periods)
    expected_rate: 0.0          # run time; Hz /diagnostics expects images at; 0: the camera_info rate
    enabled: true               # run time; false pauses the detector (no subscription); also ~/enable
    publish_detection3d: false  # also atr/detections3d (vision_msgs/Detection3DArray; needs vision_msgs)
    # QoS of any topic (read-only): qos_overrides./<ns>/<topic>.<publisher|subscription>.<history|depth|reliability>,
    # in a section for the node, e.g. /uav1/detector: ros__parameters: qos_overrides:
    #   /uav1/camera/image_raw: {subscription: {reliability: reliable}}   (docs/detector.md)
    # Per-class thresholds T1 (on z1) and T2 (on z2), run time, win over the targets file's; e.g.
    #   thresholds:
    #     box: {t1: 0.6, t2: 0.8}
    # Entries for classes the targets file does not have are ignored (with a warning).
