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
# the tolerance x Z*/1 m beyond 1 m: 2.5 mm at 2.5 m, within the accuracy the stack reaches at rest
# there (0.2 % of the depth + 0.5 mm, yawed and offset goals: bench/flight.py --depth-sweep --yawed);
# with 2 (6.25 mm at 2.5 m) the robot was allowed to stop farther than that
success/depth_exponent: 1.0
# success at rest, not while crossing the goal: where the camera stops on zero commands (the
# error's slope over the window extrapolated 0.4 s: the sim's velocity loop stops a moving camera
# after ~0.3 s of its speed) within the tolerance too. Without it the large case succeeded while the camera crossed
# the goal at 13 mm/s and came to rest 5.4 mm off (lockstep).
success/coast_s: 0.4
