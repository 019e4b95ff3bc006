"""``haco`` command line: ``train``, ``eval``, ``drive``, ``plot``.

Every config field is a flag named ``--<section>.<field>`` with section ``haco`` (learner),
``env``, ``gate`` or ``run``, e.g. ``haco train --run.total_steps 2000 --haco.batch_size 256
--gate.style rare-long``. Tuples take comma-separated values (``--haco.hidden_sizes 64,64``),
booleans ``true/false``, optional fields ``none``. A bad flag or value prints one error line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from typing import Any, Optional, Sequence

SECTIONS = ("haco", "env", "gate", "run")


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise CLIError(message)


def _section_classes():
    from haco_jax.config import HACOConfig, RunConfig
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.human.gate_config import GateConfig

    return {"haco": HACOConfig, "env": EnvConfig, "gate": GateConfig, "run": RunConfig}


def _parse_scalar(text: str, type_name: str, default: Any, flag: str):
    t = type_name.replace("typing.", "").replace(" ", "")
    optional = t.startswith("Optional[") or t.endswith("|None") or t.startswith("None|")
    if optional and text.lower() in ("none", "null", ""):
        return None
    base = t[len("Optional["):-1] if t.startswith("Optional[") else t.replace("|None", "").replace("None|", "")
    if isinstance(default, bool) or base == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise CLIError(f"{flag}: expected true/false, got {text!r}")
    if base.startswith("tuple") or isinstance(default, tuple):
        inner = base[len("tuple["):].split(",")[0].rstrip("]") if base.startswith("tuple[") else (
            type(default[0]).__name__ if default else "float")
        parts = [p for p in text.split(",") if p.strip() != ""]
        return tuple(_parse_scalar(p.strip(), inner, None, flag) for p in parts)
    try:
        if base == "int" or isinstance(default, int):
            return int(text)
        if base == "float" or isinstance(default, float):
            return float(text)
    except ValueError:
        raise CLIError(f"{flag}: expected a {base}, got {text!r}") from None
    return text


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One ``--section.field`` flag per config field (default: keep the config's value)."""
    for section, cls in _section_classes().items():
        group = parser.add_argument_group(f"{section} config ({cls.__name__})")
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else None
            group.add_argument(f"--{section}.{f.name}", dest=f"{section}.{f.name}", default=None,
                               metavar=str(f.type).replace("typing.", ""),
                               help=f"default: {default!r}")


def config_from_args(args: argparse.Namespace, base=None):
    """Apply the ``--section.field`` flags given on the command line to ``base`` (or defaults)."""
    from haco_jax.config import ExperimentConfig

    base = base or ExperimentConfig()
    classes = _section_classes()
    changes: dict[str, dict] = {s: {} for s in SECTIONS}
    for key, text in vars(args).items():
        if text is None or "." not in key:
            continue
        section, name = key.split(".", 1)
        if section not in classes:
            continue
        field = next(f for f in dataclasses.fields(classes[section]) if f.name == name)
        current = getattr(getattr(base, section), name)
        changes[section][name] = _parse_scalar(text, str(field.type), current, f"--{key}")
    try:
        sections = {s: dataclasses.replace(getattr(base, s), **changes[s]) for s in SECTIONS}
        return ExperimentConfig(**sections)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _load_run_config(run_dir: str):
    from haco_jax.config import ExperimentConfig

    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise CLIError(f"{run_dir} has no config.json: not a run folder")
    with open(path) as f:
        return ExperimentConfig.from_dict(json.load(f))


# ---------------------------------------------------------------------------------- commands
def cmd_train(args, realtime_device: Optional[str] = None) -> int:
    from haco_jax.loop import Trainer

    if args.resume:
        run_dir = os.path.abspath(args.resume)
        config = config_from_args(args, _load_run_config(run_dir))
    else:
        config = config_from_args(args)
        run_dir = None
    if realtime_device:
        config = dataclasses.replace(
            config,
            gate=dataclasses.replace(config.gate, kind=realtime_device),
            run=dataclasses.replace(config.run, realtime=True, render=True),
        )
    try:
        trainer = Trainer(config, run_dir=run_dir, resume=bool(args.resume))
    except (FileExistsError, FileNotFoundError) as err:
        raise CLIError(str(err)) from None
    print(f"run folder: {trainer.run_dir}", flush=True)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted: continue with  haco train --resume {trainer.run_dir}")
    return 0


def _checkpoint_location(path: str) -> tuple[str, Optional[int]]:
    """``(run_dir, step)`` for a run folder, its checkpoints folder or one checkpoint step."""
    path = os.path.abspath(path)
    if os.path.exists(os.path.join(path, "config.json")):
        return path, None
    if os.path.basename(path) == "checkpoints":
        return os.path.dirname(path), None
    parent = os.path.dirname(path)
    if os.path.basename(parent) == "checkpoints" and os.path.basename(path).isdigit():
        return os.path.dirname(parent), int(os.path.basename(path))
    raise CLIError(f"{path} is neither a run folder nor a checkpoint under <run>/checkpoints/")


def cmd_eval(args) -> int:
    from haco_jax import train_state as ts
    from haco_jax.checkpoint import Checkpointer
    from haco_jax.envs import make_env
    from haco_jax.evaluate import evaluate, haco_policy

    run_dir, step = _checkpoint_location(args.checkpoint)
    config = _load_run_config(run_dir)
    env = make_env(dataclasses.replace(config.env, split=args.split))
    template = ts.create(config.haco, int(env.observation_space.shape[0]), int(env.action_space.shape[0]), seed=0)
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    try:
        state, counters = ckpt.restore(template, step)
    except FileNotFoundError as err:
        raise CLIError(str(err)) from None
    step = ckpt.latest_step() if step is None else step
    result = evaluate(haco_policy(state), env, args.episodes)
    result.update({"checkpoint_step": step, "split": args.split, "run_dir": run_dir})
    out = args.out or os.path.join(run_dir, f"eval_step{step}_{args.split}.json")
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    keys = ("success_rate", "mean_cost", "mean_return", "route_completion", "episodes")
    print(json.dumps({k: result[k] for k in keys}, indent=2))
    print(f"wrote {out}")
    ckpt.close()
    return 0


def cmd_plot(args) -> int:
    from haco_jax.plotting import plot_run

    try:
        print(plot_run(args.run_dir))
    except FileNotFoundError as err:
        raise CLIError(str(err)) from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="haco", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    train = sub.add_parser("train", help="train HACO with the simulated human (paper's main experiment by default)")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    add_config_flags(train)
    drive = sub.add_parser("drive", help="a person copilots in real time (keyboard or joystick)")
    drive.add_argument("--device", choices=("keyboard", "joystick"), default="keyboard")
    drive.add_argument("--resume", metavar="RUN_DIR", help="continue an earlier session")
    add_config_flags(drive)
    ev = sub.add_parser("eval", help="evaluate a checkpoint on test scenes without the guardian")
    ev.add_argument("--checkpoint", required=True, help="run folder or <run>/checkpoints/<step>")
    ev.add_argument("--episodes", type=int, default=50)
    ev.add_argument("--split", choices=("train", "test"), default="test")
    ev.add_argument("--out", help="metrics JSON path (default: inside the run folder)")
    plot = sub.add_parser("plot", help="write curves.png of a run")
    plot.add_argument("run_dir")
    return parser


def configure_dispatch() -> None:
    """Run XLA:CPU computations inline (synchronous dispatch) unless the user set
    ``JAX_CPU_ENABLE_ASYNC_DISPATCH``; call before the first JAX computation.

    Measured (``bench/update_throughput.py``, ``bench/train_speed.py``): ``act`` on one
    observation takes 25-36 us inline against 52-107 us with async dispatch (a thread hand-off per
    call), and ``haco train`` runs at the same env steps/s either way (42.6 vs 41.9, interleaved
    2K-step runs). With async dispatch (and on GPUs) the loop's next-block sampling overlaps the
    running update block; inline, it follows it.
    """
    if "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ:
        import jax

        jax.config.update("jax_cpu_enable_async_dispatch", False)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        configure_dispatch()
        if args.command == "train":
            return cmd_train(args)
        if args.command == "drive":
            return cmd_train(args, realtime_device=args.device)
        if args.command == "eval":
            if args.episodes < 1:
                raise CLIError("--episodes must be >= 1")
            return cmd_eval(args)
        if args.command == "plot":
            return cmd_plot(args)
    except CLIError as err:
        print(f"haco: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
