# `default` with the gains of `ibvs tune docs/tune-thesis-caps.yaml` (issue 25; docs/sweep.md, "The tune
# of the target"): trial 4 of 13 flown (of 30 asked: stopped for time on a machine at load 20-37),
# the thesis' caps (0.2 m/s, 0.2 rad/s) kept. A higher gain near the goal (lambda/zero 3.1) held
# from farther out (lambda/inf 2.0, slope 17.5), damped by velocity feedback (k/d 0.27 s: de/dt is
# minus the camera's velocity; without it that gain oscillates against the velocity loop's lag).
# Lockstep, ground truth, against `default` on the held-back set (large and small cases, 4 random
# starts of which 2 under wind 0.3 m/s + gusts 0.2 m/s): see docs/sweep.md for the table.
# The values are the trial's exactly (rounded ones would fly a different flight).
depth: 1.0
use_adapt_lambda: true
lambda/lambda: 1.0
lambda/zero: 3.1182739966945237
lambda/inf: 2.0439141052799714
lambda/slope: 17.5034884505077
lambda/w: 1.0
tol/error/translation: 0.001
tol/error/rotation: 0.003
rate: 100.0
k/p: 1.0
k/i: 1.0
k/d: 0.2675319002346239
k/i_zone: 0.05
k/i_delay: 1.0
v_max: 0.2
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 1.0
success/coast_s: 0.4
