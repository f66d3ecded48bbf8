# `default` with the gains of `ibvs tune docs/tune-thesis-caps.yaml` (issue 25; docs/sweep.md, "The tune
# of the target"): trial 56 of 60 (2026-12-17, second run: the first run's best enqueued, it flew
# the same 7.92 s again), the thesis' caps (0.2 m/s, 0.2 rad/s) kept. A higher gain near the goal
# (lambda/zero 2.9) held from farther out (lambda/inf 1.8, slope 11.1), damped by velocity feedback
# (k/d 0.23 s: de/dt is minus the camera's velocity; without it that gain oscillates against the
# velocity loop's lag). Large case 7.78 s against `default`'s 8.00 s (the first run's best: 7.92 s).
# Lockstep, ground truth, against `default` and `thesis` on the held-back set (large and small
# cases, 4 random starts of which 2 under wind 0.3 m/s + gusts 0.2 m/s): see docs/sweep.md.
# The values are the trial's exactly (rounded ones would fly a different flight).
depth: 1.0
use_adapt_lambda: true
lambda/lambda: 1.0
lambda/zero: 2.8799278430905995
lambda/inf: 1.7666361761241196
lambda/slope: 11.061792991765156
lambda/w: 1.0
tol/error/translation: 0.001
tol/error/rotation: 0.003
rate: 100.0
k/p: 1.0
k/i: 1.0
k/d: 0.23264692614137103
k/i_zone: 0.05
k/i_delay: 1.0
v_max: 0.2
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 1.0
success/coast_s: 0.4
