"""``omnifuse tune``: fit the estimator's ``[filter]`` settings to a robot's own logs (Optuna studies).

Modules, one job each: :mod:`~omnifuse.tune.space` (which keys, which ranges), :mod:`~omnifuse.tune.logs`
(decode a log once per process), :mod:`~omnifuse.tune.run` (one pipeline over decoded messages: the one place
to swap for ``omnifuse.replay``), :mod:`~omnifuse.tune.objectives` (pure math: ATE, yaw, NIS consistency),
:mod:`~omnifuse.tune.study` (the Optuna study and its executors), :mod:`~omnifuse.tune.report` (the tuned TOML,
the before/after report) and :mod:`~omnifuse.tune.plot`. Optuna is the ``tune`` extra; see docs/tune.md.
"""
