"""Sweeps: grids of ``haco train`` trials on Ray (``haco sweep SPEC``) or one after another.

* :mod:`.trials`: a :class:`Trial` (one subprocess) and the skip / resume rules (one place);
* :mod:`.spec`: the JSON / TOML sweep spec -> trials;
* :mod:`.worker`: what runs one trial (in a Ray worker or here), the lock wait, retries;
* :mod:`.executor`: the driver (dependencies, skip, progress), the Ray and sequential executors;
* :mod:`.progress`: one line per trial event with env steps, elapsed and ETA;
* the command, ``haco sweep``: :mod:`haco_jax.cli.sweep`.

Ray is optional (``pip install -e '.[ray]'``); nothing here imports it until a Ray executor is made.
"""

from haco_jax.sweep.executor import RayExecutor, SequentialExecutor, ray_available, run_trials
from haco_jax.sweep.spec import SpecError, SweepSpec, load_spec, parse_spec
from haco_jax.sweep.trials import Trial, finished, resumable, train_trial

__all__ = [
    "RayExecutor",
    "SequentialExecutor",
    "SpecError",
    "SweepSpec",
    "Trial",
    "finished",
    "load_spec",
    "parse_spec",
    "ray_available",
    "resumable",
    "run_trials",
    "train_trial",
]
