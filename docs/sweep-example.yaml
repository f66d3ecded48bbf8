# An example `ibvs sweep` / `ibvs tune` spec (docs/sweep.md). Units: m, deg, sim s.
#   ibvs sweep docs/sweep-example.yaml --out /tmp/sweep-example
#   ibvs tune  docs/sweep-example.yaml --out /tmp/tune-example
name: example
# world: my_world.yaml        # relative to this file; default: the packaged world (tags 0 and 18)
profiles: [default]            # built-in names or profile YAML files; each one a variant
params: {}                     # set on every flight (servo/params), e.g. {success_frames: 5}
vary:                          # what to vary across variants (times every scenario)
  mode: grid                   # grid: the product of the lists; random: `samples` draws
  params:
    lambda/inf: [0.6, 0.8]
timeout_s: 40                  # goal timeout
hold_s: 2.0                    # the error "at rest" is taken this long after the result
final_error_limit_mm: 2.0      # a flight is good: SUCCEEDED and at rest within this of its goal

scenarios:                     # explicit ones: scenario seeds 0, 1, ...
  - {name: large, start: [-0.9, -0.5, 2.0, 18.0], tag: 0, depth: 1.0}
  - {name: small, start: [-0.2, 0.2, 1.4, 10.0], tag: 0, depth: 1.0}
  - name: small-windy
    start: [-0.2, 0.2, 1.4, 10.0]
    weather: {noise: 0.1, wind: [0.3, 0.0], gust: 0.2}
    sim_seed: 3

random:                        # scenario seeds first_seed .. first_seed + count - 1
  count: 20
  first_seed: 1000
  tags: [0, 18]
  altitude_m: [0.8, 2.5]       # start height
  radius: [0.0, 0.5]           # start distance from the tag, times the height
  yaw_deg: [-180, 180]
  depth_m: [0.6, 1.5]          # goal: camera this high above the tag ...
  offset_m: [0.0, 0.2]         # ... this far beside it ...
  goal_yaw_deg: [-180, 180]    # ... turned this much
  features: [moments, points]  # the goal's feature set, one drawn per flight
  weather:                     # one drawn per flight
    - {}                       # calm
    - {noise: 0.1, wind: [0.3, 0.0], gust: 0.2, seeds: 2}   # sim --seed 0 or 1

tune:                          # `ibvs tune` only
  trials: 24
  seed: 0
  base_profile: default        # the tuned profile = this one + the best values
  objective: median            # of the set's settling times: median, mean (every flight counts) or max
  enqueue:                     # candidates flown right after the base profile's own values
    - {lambda/zero: 2.5, lambda/inf: 1.0}
  params:                      # {min, max} within the running controller's ranges; {} = its range
    lambda/zero: {min: 1.0, max: 4.0}
    lambda/inf: {min: 0.3, max: 1.2}
    lambda/slope: {min: 1.0, max: 20.0}
    lambda/w: {min: 0.5, max: 2.5}
    k/d: {min: 0.0, max: 0.3}
  holdout:                     # flown after the search with `compare` and the tuned profile
    thesis_cases: [large, small]
    count: 10
    first_seed: 50000
    compare: [default, thesis]
