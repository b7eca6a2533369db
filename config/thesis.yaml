# The thesis' own detector (chapter 3) as a params file: its statistic exactly (z1 the mean
# brightness inside the silhouette, z2 the share of the surround below binarize_threshold,
# eqs. 3.2-3.3), bright targets on dark ground, the equal-weight dual score and the class
# competition by score. The thresholds are the ones chosen for it on the simulated thesis
# scenarios (Lambertian shading leaves a lit target's mean brightness z1 at ~0.6-0.8, a
# sphere's at ~0.55-0.8; T2 = 0.8 allows 20 % bright pixels in the surround). Every parameter
# not named here keeps its default (config/detector.yaml).
#   detector --ros-args --params-file config/thesis.yaml
#   atr detect BAG -o OUT.mcap --params config/thesis.yaml
/**:
  ros__parameters:
    statistic: thesis
    polarity: bright
    a: 0.5
    competition: score
    default_t1: 0.6
    default_t2: 0.8
    thresholds:
      sphere: {t1: 0.5, t2: 0.8}
