"""The sweep spec: a JSON (``.json``) or TOML (``.toml``) file naming a grid of trials.

Keys (only ``methods`` and ``seeds`` are required)::

    run_root = "runs/sweep"         # each trial is the run folder <run_root>/<name> (+ <name>.log)
    methods = ["haco", "sac-rs"]    # haco train --method M
    seeds = [0, 1, 2]               # --run.seed S (a list, or a count N for seeds 0..N-1)
    flags = ["--run.total_steps", "30000"]   # flags of every trial (a list, or one string)
    cpus_per_trial = 1              # Ray CPUs per trial (default 1)
    max_retries = 3                 # Ray retries of a trial whose worker died (default 3)

    [variants]                      # name -> flags; default: one unnamed variant without flags
    base = []
    constant-cost = ["--haco.cost_fn", "constant"]

    [method_flags]                  # method -> extra flags for that method's trials
    sac-rs = "--run.total_steps 200000"

Trial names are ``<method>-<variant>-s<seed>`` (``<method>-s<seed>`` without ``variants``);
each trial is ``haco train --run.name NAME --run.run_root ROOT --run.seed S --method M <flags>
<method_flags> <variant flags>``. Relative ``run_root`` paths are relative to the working
directory of ``haco sweep``. Every trial's flags are checked before anything runs; a bad spec is
one error line (:class:`SpecError`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import tomllib
from typing import Optional

from haco_jax.sweep.trials import train_trial

KEYS = ("run_root", "methods", "seeds", "flags", "variants", "method_flags", "cpus_per_trial", "max_retries")
RESERVED = ("--run.name", "--run.run_root", "--run.seed", "--method", "--resume")


class SpecError(ValueError):
    """A bad sweep spec; the message is one line."""


def _flags(value, where: str) -> list:
    if isinstance(value, str):
        return shlex.split(value)
    if isinstance(value, list) and all(isinstance(v, (str, int, float)) and not isinstance(v, bool) for v in value):
        return [str(v) for v in value]
    raise SpecError(f"{where} must be a list of strings or one string, got {value!r}")


@dataclasses.dataclass
class SweepSpec:
    """A parsed spec (see the module docstring)."""

    methods: list
    seeds: list
    run_root: str = os.path.join("runs", "sweep")
    flags: list = dataclasses.field(default_factory=list)
    variants: Optional[dict] = None
    method_flags: dict = dataclasses.field(default_factory=dict)
    cpus_per_trial: float = 1.0
    max_retries: int = 3

    def trials(self, cwd: Optional[str] = None) -> list:
        """The grid as :class:`Trial` s, method-major, then variant, then seed."""
        out = []
        variants = self.variants if self.variants is not None else {None: []}
        for method in self.methods:
            for variant, vflags in variants.items():
                for seed in self.seeds:
                    name = f"{method}-s{seed}" if variant is None else f"{method}-{variant}-s{seed}"
                    flags = ["--method", method, *self.flags, *self.method_flags.get(method, []), *vflags]
                    out.append(train_trial(name, self.run_root, seed, flags, _total_steps(flags), cwd))
        return out


def _total_steps(flags: list) -> Optional[int]:
    """The last ``--run.total_steps`` value in ``flags`` (None: the default, read from config.json)."""
    values = [flags[i + 1] for i in range(len(flags) - 1) if flags[i] == "--run.total_steps"]
    return int(values[-1]) if values and values[-1].isdigit() else None


def parse_spec(data: dict, source: str = "spec") -> SweepSpec:
    """A :class:`SweepSpec` from the decoded file; :class:`SpecError` on any problem."""
    from haco_jax.config.flags import METHODS

    if not isinstance(data, dict):
        raise SpecError(f"{source}: the top level must be a table / object")
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise SpecError(f"{source}: unknown keys {unknown}; allowed: {list(KEYS)}")
    for key in ("methods", "seeds"):
        if key not in data:
            raise SpecError(f"{source}: '{key}' is required")
    methods = data["methods"]
    if isinstance(methods, str):
        methods = [methods]
    if not isinstance(methods, list) or not methods or any(m not in METHODS for m in methods):
        raise SpecError(f"{source}: methods must be a non-empty list of {tuple(METHODS)}, got {data['methods']!r}")
    seeds = data["seeds"]
    if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1:
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or any(not isinstance(s, int) or isinstance(s, bool) for s in seeds):
        raise SpecError(f"{source}: seeds must be a count >= 1 or a non-empty list of integers, got {data['seeds']!r}")
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"{source}: seeds repeat: {seeds}")
    variants = data.get("variants")
    if variants is not None:
        if not isinstance(variants, dict) or not variants:
            raise SpecError(f"{source}: variants must be a non-empty table of name -> flags")
        variants = {str(k): _flags(v, f"{source}: variants.{k}") for k, v in variants.items()}
        bad = [k for k in variants if not k or any(c in k for c in "/ \\")]
        if bad:
            raise SpecError(f"{source}: variant names must be non-empty without spaces or slashes: {bad}")
    method_flags = data.get("method_flags", {})
    if not isinstance(method_flags, dict) or any(m not in methods for m in method_flags):
        raise SpecError(f"{source}: method_flags must be a table keyed by the spec's methods {methods}")
    cpus = data.get("cpus_per_trial", 1)
    if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or cpus <= 0:
        raise SpecError(f"{source}: cpus_per_trial must be a number > 0, got {cpus!r}")
    retries = data.get("max_retries", 3)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise SpecError(f"{source}: max_retries must be an integer >= 0, got {retries!r}")
    run_root = data.get("run_root", os.path.join("runs", "sweep"))
    if not isinstance(run_root, str) or not run_root:
        raise SpecError(f"{source}: run_root must be a non-empty path")
    spec = SweepSpec(
        methods=list(methods),
        seeds=list(seeds),
        run_root=run_root,
        flags=_flags(data.get("flags", []), f"{source}: flags"),
        variants=variants,
        method_flags={m: _flags(f, f"{source}: method_flags.{m}") for m, f in method_flags.items()},
        cpus_per_trial=float(cpus),
        max_retries=retries,
    )
    check_trials(spec, source)
    return spec


def check_trials(spec: SweepSpec, source: str) -> None:
    """Parse every trial's ``haco train`` flags (and build its config) now, not in the workers."""
    from haco_jax.config.flags import CLIError, config_from_args, train_flag_parser

    parser = train_flag_parser()
    for trial in spec.trials():
        argv = trial.cmd[4:]  # (train) --run.name N --run.run_root R --run.seed S --method M <the spec's flags>
        reserved = sorted({a.split("=")[0] for a in argv[8:]} & set(RESERVED))
        if reserved:
            raise SpecError(f"{source}: trial {trial.name}: flags {reserved} are set by the sweep")
        try:
            config_from_args(parser.parse_args(argv))
        except (CLIError, ValueError, TypeError) as err:
            raise SpecError(f"{source}: trial {trial.name}: {err}") from None


def load_spec(path: str) -> SweepSpec:
    """Read and check a ``.json`` / ``.toml`` spec file."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as err:
        raise SpecError(f"cannot read the sweep spec {path}: {err.strerror}") from None
    try:
        if path.endswith(".toml"):
            data = tomllib.loads(raw.decode())
        elif path.endswith(".json"):
            data = json.loads(raw)
        else:
            raise SpecError(f"{path}: a sweep spec is a .json or .toml file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SpecError(f"{path}: not valid {os.path.splitext(path)[1][1:].upper()}: {err}") from None
    return parse_spec(data, path)
