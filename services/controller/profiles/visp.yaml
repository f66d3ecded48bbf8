# The `default` profile with ViSP's classical law instead of the thesis' four PIDs:
# v = -lambda(x) (L cVe eJe)^+ e on (vx, vy, vz, wz), L from the current features, ViSP's adaptive
# gain evaluated at ||(L cVe eJe)^+ e||_inf (yaw included). One gain for every axis: the k/* and
# lambda/w* keys do not apply to this law. Same caps, tolerances and compensation as `default`.
law: visp
interaction: current

use_adapt_lambda: true
lambda/lambda: 1.0
lambda/zero: 1.5
lambda/inf: 0.6
lambda/slope: 5.0

tol/error/translation: 0.001
tol/error/rotation: 0.003

rate: 100

v_max: 0.2
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 2.0
# success at rest, not while crossing the goal: where the camera stops on zero commands (the
# error's slope over the window extrapolated 0.4 s: the sim's velocity loop stops a moving camera
# after ~0.3 s of its speed) within the tolerance too. Without it the large case succeeded while the camera crossed
# the goal at 13 mm/s and came to rest 5.4 mm off (lockstep).
success/coast_s: 0.4
