# Issue 25's target (docs/sweep.md, "The tune of the target"): on the thesis' caps (v_max 0.2 m/s,
# w_max 0.2 rad/s, kept from the `default` profile), settle the large case closer to its physical
# limit (1.435 m at 0.2 m/s = 7.18 s, plus the velocity rise) than `default` (8.0 s) without losing
# the random or disturbed starts.     ibvs tune docs/tune-thesis-caps.yaml --out /tmp/tune-caps
#
# What bounds settling there: the cap holds the speed at 0.2 m/s until |lambda(e) e| < v_max, then
# the error decays at about lambda/zero x k/p per s, lagged by the vehicle's velocity loop; a high
# lambda/zero alone overshoots (the lag), velocity damping (k/d: de/dt is minus the camera's
# velocity) lets it rise. The integral (k/i, only within k/i_zone after k/i_delay) matters in wind.
name: thesis-caps
profiles: [default]
timeout_s: 20
hold_s: 2.0
# 5 mm at rest: under gusts (sigma 0.2 m/s) nothing comes to rest within 2 mm (the first tune:
# 2.2 mm at best), and an infeasible set leaves the search nothing to rank but bad flights
final_error_limit_mm: 5.0
scenarios:
  - {name: large, start: [-0.9, -0.5, 2.0, 18.0]}
  - name: large-windy
    start: [-0.9, -0.5, 2.0, 18.0]
    weather: {noise: 0.1, wind: [0.3, 0.0], gust: 0.2}
random:
  count: 2
  first_seed: 100
  tags: [0]
  altitude_m: [1.0, 2.0]
  radius: [0.0, 0.5]
  yaw_deg: [-45, 45]
  depth_m: [0.8, 1.5]
  offset_m: [0.0, 0.2]
  goal_yaw_deg: [-45, 45]
  weather:   # each random start calm or disturbed (its seed draws which, and the gusts' seed)
    - {}
    - {noise: 0.1, wind: [0.3, 0.0], gust: 0.2, seeds: 10}
tune:
  trials: 30
  seed: 0
  base_profile: default
  objective: mean   # every flight of the set counts (the median of four ignored the large case)
  params:
    lambda/zero: {min: 1.0, max: 6.0}
    lambda/inf: {min: 0.3, max: 1.2}
    lambda/slope: {min: 1.0, max: 40.0}
    k/d: {min: 0.0, max: 0.4}
    k/i: {min: 0.0, max: 2.0}
  enqueue:   # after `default` itself: the `fast` profile's gain shape (damped high gain) at the caps
    - {lambda/zero: 4.0, lambda/inf: 1.2, lambda/slope: 20.0, k/d: 0.2, k/i: 0.0}
    - {lambda/zero: 3.0, lambda/inf: 0.8, lambda/slope: 10.0, k/d: 0.15, k/i: 1.0}
  holdout:
    thesis_cases: [large, small]
    count: 6
    first_seed: 50000
    compare: [default, thesis]
