# The default detector with the outline search on (docs/detector.md "The outline search"): every
# class's silhouette outline is also matched against the image's edges, polarity-free, and a
# place the region search has no candidate for becomes a candidate when its outline is there (a
# target across runway keys or stripes, whose surround is not one background). Region candidates
# do not change. It costs about 1.5x per frame (three classes, or five of many azimuths)
# (README "The outline search"). Every parameter not named here keeps its default
# (config/detector.yaml).
#   detector --ros-args --params-file config/outline.yaml
#   atr detect BAG -o OUT.mcap --params config/outline.yaml
#   atr suite -o DIR --variant outline=config/outline.yaml
/**:
  ros__parameters:
    outline_search: true
