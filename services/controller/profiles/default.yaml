# Our tuning: P-dominant, adaptive gain, control law on every frame, attitude compensation on.
# The thesis' caps (0.2 m/s, 0.2 rad/s) are kept so both profiles fly the same scenarios.
depth: 1.0

use_adapt_lambda: true

lambda/lambda: 1.0

lambda/zero: 1.5
lambda/inf: 0.6
lambda/slope: 5.0

lambda/w: 1.0

tol/error/translation: 0.001
tol/error/rotation: 0.003

rate: 100

k/p: 1.0
k/i: 1.0
k/d: 0.0
# integral only on a steady offset (wind): |e| within 5 cm for 1 s; approach tails are not integrated
k/i_zone: 0.05
k/i_delay: 1.0

v_max: 0.2
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 2.0
# success at rest, not while crossing the goal: the error's slope over the window below 2 mm/s
# (x depth^2 like the tolerance); without it the camera crossed at 13-15 mm/s and coasted to rest
# 5.4 mm from the goal in the large case (0.44 mm with it, lockstep)
success/max_rate: 0.002
