# Default world of `ibvs sim`. Units: metres, degrees for yaw.
# A tag with yaw 0 lies with the top of its printed pattern toward world +x, so a robot with
# yaw 0 (image-up = body forward = world +x) sees it upright.
tags:
  - id: 0            # the thesis' target, at the origin
    family: 36h11
    size: 0.20       # black square edge, m (the face with its white margin is 0.25 m)
    x: 0.0
    y: 0.0
    yaw_deg: 0.0
  - id: 18           # the thesis' example id, ~1 m away: target selection by id matters
    family: 36h11
    size: 0.20
    x: 0.9
    y: 0.45
    yaw_deg: 30.0
ground:
  rgb: [0.45, 0.45, 0.45]
light:
  ambient: 0.4       # gray level added everywhere (0..1)
  diffuse: 0.6       # directional light from straight above (0..1)
