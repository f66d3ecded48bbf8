# Beyond the thesis (its stated limit: aggressive manoeuvres): 1 m/s with attitude compensation.
# Same law as `default`; at 1 m/s the sim's velocity loop lags (~0.4 s) behind the command, so a
# plain high gain oscillates (linf 2: 10 cm overshoot). A derivative term (k/d 0.2 s: de/dt is
# minus the camera's velocity, i.e. velocity damping) lets the adaptive gain rise to 4 near the goal
# (steep slope: 1.2 far off, 2.6 at 10 cm, 4 at the goal) for a short tail; faster yaw.
# Large case over the bus: 2.90 s settling, 0.1 cm overshoot (without k/d, 1.5/1.2: 3.53 s).
depth: 1.0

use_adapt_lambda: true

lambda/lambda: 1.0

lambda/zero: 4.0
lambda/inf: 1.2
lambda/slope: 20.0

lambda/w: 2.5

tol/error/translation: 0.001
tol/error/rotation: 0.003

rate: 100

k/p: 1.0
k/i: 0.0
k/d: 0.2

v_max: 1.0
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 2.0
# success at rest, not while crossing the goal: where the camera stops on zero commands (the
# error's slope over the window extrapolated 0.4 s: the sim's velocity loop stops a moving camera
# after ~0.3 s of its speed) within the tolerance too. Without it the large case succeeded while the camera crossed
# the goal at 13 mm/s and came to rest 5.4 mm off (lockstep).
success/coast_s: 0.4
