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
