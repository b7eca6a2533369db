# Parameters of the fusion node (ROS 2 params-file layout). Run it with
#   fusion --ros-args --params-file config/fusion.yaml
# and use the same file offline: atr fuse BAG ... -o OUT.mcap --params config/fusion.yaml
# Every parameter is declared with a description and range (ros2 param describe /fusion NAME;
# docs/fusion.md explains each); all but the read-only ones (method, input_topics, uav_namespaces, world_frame,
# camera_mount, targets_file, input_deadline) can be changed on a running node, a bad value is refused with the reason.
/**:
  ros__parameters:
    method: evidence            # evidence (log-odds, default) | geometric (thesis 5.1) | relative (thesis 5.2)
    # input_topics: [/uav1/atr/detections, /uav2/atr/detections]   # absent or empty: discover */atr/detections
    # Which inputs are taken (docs/fusion.md "Trusting the inputs"): any process on the DDS domain
    # can publish detections, so the fusion discovers UAVs only in these namespaces, refuses frames
    # that break the limits below (counted per UAV in /diagnostics, a throttled warning), and a
    # detection topic with two publishers is refused until one is gone.
    uav_namespaces: ["/uav*"]   # rcl wildcards (* one token, ** any); input_topics are fused whatever their namespace
    max_frame_rate: 60.0        # Hz of fusion clock per UAV; more frames are refused (rate_limited)
    max_points_per_message: 500 # a frame with more candidates is refused (too_many_points; a detector's frame holds tens)
    stamp_tolerance: 10.0       # s: a frame stamped this far ahead of the fusion's clock, or of its UAV's newest stamp plus the clock time since, is refused
    publish_rate: 2.0           # Hz of atr/fused and atr/fused_markers (offline: in bag time)
    world_frame: map
    camera_mount: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # body->optical [x, y, z, roll, pitch, yaw] (m, rad) when NS/pose is the body pose, as the detector's; zeros: NS/pose is the optical frame
    ground_height: 0.0          # the ground plane z = ground_height
    targets_file: ""            # empty: the installed config/targets.yaml (class names, sizes, symmetries)
    input_deadline: 0.0         # s; > 0 requests a DDS deadline (publishers must offer one at least as short)
    stale_timeout: 2.0          # s without detections before a UAV is marked stale in /diagnostics
    max_pose_age: 0.2           # s between a detection frame's stamp and the pose giving its view
    reorder_window: 0.5         # s of stamp time frames wait to be fused in stamp order
    max_age: 120.0              # s (stamp time) a target may go undetected before it is pruned
    max_tracks: 500             # cap on live targets (the weakest of the UAV that started the most are pruned)
    max_tracks_per_uav: 250     # budget of live targets one UAV started (its weakest are pruned, never another UAV's)
    max_range: 500.0            # m of slant range a frame is taken to have searched (the detector's max_range)
    edge_margin_px: 2.0         # px inside the image border (plus half the target) to count as seen
    publish_tentative: true     # also publish targets not (yet) declared, with declared = 0
    suppress_overlaps: true     # overlapping targets of different classes: publish the stronger only
    pixel_sigma: 1.5            # px, noise of a detection's footprint-centre pixel
    attitude_sigma_deg: 0.3     # deg, attitude noise of the poses
    min_position_sigma: 0.5     # m, floor on a detection's position noise
    default_position_sigma: 2.0 # m, position noise of a detection without a known view
    gate_sigma: 3.0             # association gate, standard deviations
    max_gate_distance: 6.0      # m, association gate cap
    # The threshold pair of the averaged metrics (thesis Figs. 5.1-5.4), chosen on the real
    # detector's output of the simulated chapter 5 scenario (test/test_fusion_sim.py, sphere-only
    # search, the default contrast statistic): the spheres average z1 0.78-0.94, z2 0.88-1.0; the
    # box that the sphere templates fit averages z1 0.80 but z2 0.76 (its corners spill over the
    # disk's surround); clutter reaches z1 0.70-0.75 once. So t2 = 0.80 rejects the box's averaged
    # pair, t1 = 0.75 the clutter, and a frame that saw a target without a candidate (below the
    # detector's T1 = 0.7) counts miss_z1 = 0.65 and miss_z2 = t2 (no candidate says nothing of z2).
    geometric:                  # thesis method 1 with pose
      t1: 0.75                  # threshold on the averaged z1
      t2: 0.80                  # threshold on the averaged z2
      miss_z1: 0.65             # z1 counted when the view covered the target but no candidate came
      miss_z2: 0.80
      min_frames: 2             # frames averaged before a failing target is dropped
    relative:                   # thesis method 2 (one UAV, straight flight)
      t1: 0.75                  # as geometric
      t2: 0.80
      miss_z1: 0.65
      miss_z2: 0.80
      min_frames: 2
      match_axis: v             # image coordinate the flight leaves unchanged (v: row, thesis x)
      tolerance_px: 6.0
      shift_tolerance_px: 20.0
    # The evidence calibration (score_offset, score_slope, p_detect) was fitted on the real
    # detector's output (the default contrast statistic, no params file) on scenarios the tests do
    # not score it on: the sample bags single_box, boxes_stripe, spheres_truck, tank_tree,
    # ch5_four_frames and dark_targets (all five classes searched) and swarm3 with seed 12 (the
    # swarm test uses seed 11): 113 frames, 1282 candidates labelled against the ground truth with
    # the evaluation's matching (389 hits, 893 false alarms; don't-care left out), 410 present
    # targets (refitted 24 December after the detector's local background; before: 0.795, 23.8): a logistic fit of the detector's score (atr_ros.core.fusion.calibrate.fit_score_llr)
    # and the fraction of present targets with a candidate. z1_weight serves statistic: pair only
    # (the thesis detector's (z1, z2) fit). Refit after a detector change with (bags from atr
    # simulate + atr detect):
    #   atr fuse DET1.mcap DET2.mcap ... --fit-evidence --truth SIM1.mcap SIM2.mcap ...
    evidence:                   # log-odds existence (default)
      statistic: score          # hit LLR = slope * (score - offset) (score), or from w z1 + (1 - w) z2 (pair)
      z1_weight: 0.239          # w of statistic: pair
      score_offset: 0.789       # the score at which a candidate is as likely a target as clutter
      score_slope: 21.0         # LLR per unit of score
      max_llr: 4.0              # clip of one frame's LLR
      p_detect: 0.95            # a miss in view adds log(1 - p_d), p_d = p_detect / (1 + (resolution_px / a)^resolution_slope)
      # a = the target's apparent size (f * longer side / slant range, px). NOT fitted: on the 113
      # calibration frames above the present targets span a = 9.9-85 px and their detection rate
      # shows no size dependence (fit_detection_curve gains 0.0 log-likelihood over one rate; its
      # a50 is unidentified below 9.9 px). 4 px / 4 is a prior consistent with that that only takes
      # the negative evidence away from targets a frame cannot resolve. 0 turns it off.
      resolution_px: 4.0        # apparent size (px) at which p_d = p_detect / 2
      resolution_slope: 4.0     # steepness of p_d in log apparent size
      source_correlation: 0.25  # rho: n frames of one UAV count n / (1 + (n-1) rho)
      prior_log_odds: 0.0
      confirm_log_odds: 2.2     # declared at p >= 0.9
      drop_log_odds: -2.2       # pruned at p <= 0.1
