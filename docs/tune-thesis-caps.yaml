# The modest tune of issue 25's target (docs/sweep.md): on the thesis' caps (v_max 0.2 m/s,
# w_max 0.2 rad/s, kept from the `default` profile), settle the large case faster without losing
# the random or disturbed starts.   ibvs tune docs/tune-thesis-caps.yaml --out /tmp/tune-caps
name: thesis-caps
profiles: [default]
timeout_s: 30
hold_s: 2.0
final_error_limit_mm: 2.0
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
  depth_m: [0.8, 1.5]
  offset_m: [0.0, 0.2]
tune:
  trials: 10
  seed: 0
  base_profile: default
  params:
    lambda/zero: {min: 1.0, max: 4.0}
    lambda/inf: {min: 0.3, max: 1.0}
    lambda/slope: {min: 1.0, max: 20.0}
    k/d: {min: 0.0, max: 0.3}
  holdout:
    thesis_cases: [large, small]
    count: 4
    first_seed: 50000
    compare: [default, thesis]
