"""The scripts behind every table and figure in ``results/`` (not installed with ``haco_jax``).

Run each from the repository root as ``python experiments/<script>.py`` (the one-off studies:
``python experiments/probes/<script>.py``); each puts the repository root first on ``sys.path``,
so it imports this checkout's ``haco_jax`` and ``experiments.common``. ``docs/experiments.md``
lists them.
"""
