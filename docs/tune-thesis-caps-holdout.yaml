# The held-back set of docs/tune-thesis-caps.yaml (tune.holdout; what `ibvs tune` writes as
# holdout.yaml) with `default` and `caps-tuned` as its two variants: docs/sweep.md, the tune of
# the target.  ibvs sweep docs/tune-thesis-caps-holdout.yaml --out /tmp/holdout
#   ibvs demo --spec docs/tune-thesis-caps-holdout.yaml --scenario-seed 50001 --variant 1
name: thesis-caps-holdout
profiles:
- default
- caps-tuned
params: {}
vary:
  mode: grid
  samples: 1
  seed: 0
  params: {}
scenarios:
- name: large
  start:
  - -0.9
  - -0.5
  - 2.0
  - 18.0
  tag: 0
  depth: 1.0
  x: 0.0
  y: 0.0
  yaw_deg: 0.0
  features: moments
  weather:
    noise: 0.0
    wind:
    - 0.0
    - 0.0
    gust: 0.0
    seeds: 1
  sim_seed: 0
- name: small
  start:
  - -0.2
  - 0.2
  - 1.4
  - 10.0
  tag: 0
  depth: 1.0
  x: 0.0
  y: 0.0
  yaw_deg: 0.0
  features: moments
  weather:
    noise: 0.0
    wind:
    - 0.0
    - 0.0
    gust: 0.0
    seeds: 1
  sim_seed: 0
random:
  count: 4
  first_seed: 50000
  tags:
  - 0
  altitude_m:
  - 1.0
  - 2.0
  radius:
  - 0.0
  - 0.5
  yaw_deg:
  - -45.0
  - 45.0
  depth_m:
  - 0.8
  - 1.5
  offset_m:
  - 0.0
  - 0.2
  goal_yaw_deg:
  - -45.0
  - 45.0
  features:
  - moments
  weather:
  - noise: 0.0
    wind:
    - 0.0
    - 0.0
    gust: 0.0
    seeds: 1
  - noise: 0.1
    wind:
    - 0.3
    - 0.0
    gust: 0.2
    seeds: 10
  in_view_margin: 0.7
sim_args: []
timeout_s: 20.0
hold_s: 2.0
final_error_limit_mm: 2.0
