"""``ibvs sweep`` and ``ibvs tune``: many lockstep flights in parallel on Ray (docs/sweep.md).

- :mod:`.spec`: the sweep spec (YAML) and its expansion into seeded flights (pure);
- :mod:`.worker`: one flight on one isolated stack (reuses ``services.task_cli.flight.fly``);
- :mod:`.pool`: the Ray workers on loopback, retries, results as they finish;
- :mod:`.report`: summary table and plots from the JSON lines;
- :mod:`.tune`: Optuna over the controller's parameters on the same workers.
"""
