# The thesis' own values (params.yaml, listing 5.5, and the caps of chapter 4/6), for side-by-side
# flights against `default`. The thesis had no attitude compensation.
depth: 1.0

use_adapt_lambda: true

lambda/lambda: 1.0

lambda/zero: 1.2
lambda/inf: 0.4
lambda/slope: 5.0

lambda/w: 0.25

tol/error/translation: 0.00001
tol/error/rotation: 0.005

rate: 20

k/p: 0.8
k/i: 0.005
k/d: 0.001

# not in listing 5.5: the saturation of chapter 4 and the thesis' (absent) compensation
v_max: 0.2
w_max: 0.2
attitude_compensation: false
