# Beyond the thesis (its stated limit: aggressive manoeuvres): 1 m/s with attitude compensation.
# Same law as `default`, with a higher gain floor so the 1 m/s cap is reached, and a faster yaw.
depth: 1.0

use_adapt_lambda: true

lambda/lambda: 1.0

lambda/zero: 1.5
lambda/inf: 1.2
lambda/slope: 5.0

lambda/w: 2.5

tol/error/translation: 0.001
tol/error/rotation: 0.003

rate: 100

k/p: 1.0
k/i: 0.0
k/d: 0.0

v_max: 1.0
w_max: 0.2
attitude_compensation: true
success_frames: 10
success/depth_exponent: 2.0
