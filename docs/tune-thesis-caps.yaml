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
final_error_limit_mm: 2.0
# The tuning set: the large case and one calm random start (seed 103: 1.0 m to fly). The disturbed
# starts are in the held-back set only: under gusts of sigma 0.2 m/s (the speed cap) nothing comes
# to rest within a few mm (default: ABORTED at 20 s, 7 mm off, in the first attempt of this tune),
# so they cannot be a feasibility constraint, and each costs a 20 s timeout per trial.
scenarios:
  - {name: large, start: [-0.9, -0.5, 2.0, 18.0]}
random:
  count: 1
  first_seed: 103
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
  trials: 60
  seed: 1
  base_profile: default
  objective: max   # the slowest flight of the set: the large case (the random one must stay good)
  params:
    lambda/zero: {min: 1.0, max: 6.0}
    lambda/inf: {min: 0.3, max: 3.0}   # the gain where the command leaves the cap: high = brake late
    lambda/slope: {min: 0.0, max: 40.0}
    k/d: {min: 0.0, max: 0.3}
  enqueue:   # after `default` itself: a higher gain undamped, a little damped, the first run's best
    - {lambda/zero: 3.0, lambda/inf: 1.5, lambda/slope: 10.0, k/d: 0.0}
    - {lambda/zero: 2.5, lambda/inf: 1.0, lambda/slope: 5.0, k/d: 0.05}
    - {lambda/zero: 3.1182739966945237, lambda/inf: 2.0439141052799714, lambda/slope: 17.5034884505077,
       k/d: 0.2675319002346239}
  holdout:   # large, small, 4 random starts (seeds 50001 and 50002 disturbed)
    thesis_cases: [large, small]
    count: 4
    first_seed: 50000
    compare: [default, thesis]
