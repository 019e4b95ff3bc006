"""``haco`` command line: ``train``, ``eval``, ``drive``, ``plot``.

``haco eval --checkpoint RUN_OR_STEP`` evaluates a checkpoint of a ``haco train`` run; ``haco eval
--policy FILE`` a committed policy (``<run>/policy.msgpack``, written by every training run: HACO,
SAC-RS, BC). Both run the deterministic policy without the guardian on ``--split`` (test) or
``--scene-seeds``, with the run's env settings (``--env.<field>`` flags override them).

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

SECTIONS = ("haco", "sac", "env", "gate", "run")
METHODS = ("haco", "sac-rs")  # haco_jax.config.METHODS (not imported here: keeps `haco --help` fast)


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise CLIError(message)


def _section_classes():
    from haco_jax.config import HACOConfig, RunConfig, SACConfig
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.human.gate_config import GateConfig

    return {"haco": HACOConfig, "sac": SACConfig, "env": EnvConfig, "gate": GateConfig, "run": RunConfig}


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

    method = getattr(args, "method", None)
    try:
        if base is None:
            base = ExperimentConfig.for_method(method or "haco")
        elif method is not None and method != base.method:
            raise CLIError(f"this run was trained with --method {base.method}; it cannot continue as {method}")
    except ValueError as err:
        raise CLIError(str(err)) from None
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
        return ExperimentConfig(method=base.method, **sections)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _load_run_config(run_dir: str):
    from haco_jax.config import ExperimentConfig

    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise CLIError(f"{run_dir} has no config.json: not a run folder")
    try:
        with open(path) as f:
            return ExperimentConfig.from_dict(json.load(f))
    except (OSError, ValueError, TypeError) as err:
        raise CLIError(f"{path} is not a usable run config: {err}") from None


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
    except (FileExistsError, FileNotFoundError, RuntimeError, ValueError) as err:
        raise CLIError(str(err)) from None
    print(f"run folder: {trainer.run_dir.path}", flush=True)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted: continue with  haco train --resume {trainer.run_dir.path}")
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


EVAL_PRINT_KEYS = ("success_rate", "safe_success_rate", "mean_cost", "collisions_per_episode",
                   "mean_return", "route_completion", "episodes")


def _eval_env_config(args, env_config):
    """The env settings of an evaluation: ``env_config`` with ``--env.*`` flags, the split and
    any ``--scene-seeds`` applied."""
    from haco_jax.config import ExperimentConfig
    from haco_jax.envs.env_config import EnvConfig

    env_config = env_config if env_config is not None else EnvConfig()
    env_config = config_from_args(args, ExperimentConfig(env=env_config)).env
    changes: dict[str, Any] = {"split": args.split}
    if args.scene_seeds is not None:
        changes["scene_seeds"] = args.scene_seeds
    try:
        return dataclasses.replace(env_config, **changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _run_eval(args, state, env, extra: dict, default_out: str) -> int:
    """Evaluate the deterministic policy of ``state`` on ``env``; write and print the metrics."""
    from haco_jax.evaluate import evaluate, haco_policy

    episodes = args.episodes if args.episodes is not None else (
        len(args.scene_seeds) if args.scene_seeds is not None else 50)
    obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    if (state.obs_dim, state.act_dim) != (obs_dim, act_dim):
        raise CLIError(f"the policy takes {state.obs_dim} observations and gives {state.act_dim} actions "
                       f"but this env has {obs_dim} and {act_dim} (set the env flags it was trained with, "
                       f"e.g. --env.lidar_beams)")
    env_config = env.unwrapped.env_config
    result = evaluate(haco_policy(state), env, episodes)
    result.update({"split": args.split, "scene_seeds": list(env_config.seeds),
                   "crash_terminates": env_config.crash_terminates, **extra})
    out = args.out or default_out
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps({k: result[k] for k in EVAL_PRINT_KEYS}, indent=2))
    print(f"wrote {out}")
    return 0


def _eval_tag(args) -> str:
    return args.split if args.scene_seeds is None else "seeds"


def cmd_eval(args) -> int:
    if args.policy is not None:
        return cmd_eval_policy(args)
    from haco_jax.checkpoint import CheckpointError, Checkpointer
    from haco_jax.envs import make_env
    from haco_jax.learners import make_learner

    run_dir, step = _checkpoint_location(args.checkpoint)
    config = _load_run_config(run_dir)
    env = make_env(_eval_env_config(args, config.env))
    template = make_learner(config).create(int(env.observation_space.shape[0]), int(env.action_space.shape[0]), seed=0)
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), writer=False)
    try:
        try:
            if step is None:
                step, state, _, _ = ckpt.restore_latest(template)
            else:
                state, _, _ = ckpt.restore(template, step)
        except (FileNotFoundError, CheckpointError) as err:
            raise CLIError(str(err)) from None
        return _run_eval(args, state, env, {"checkpoint_step": step, "run_dir": run_dir},
                         os.path.join(run_dir, f"eval_step{step}_{_eval_tag(args)}.json"))
    finally:
        ckpt.close()
        env.close()


def cmd_eval_policy(args) -> int:
    """``haco eval --policy FILE``: a committed policy (:mod:`haco_jax.policy_file`)."""
    from haco_jax.envs import make_env
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.policy_file import PolicyFileError, load_policy

    try:
        policy = load_policy(args.policy)
    except PolicyFileError as err:
        raise CLIError(str(err)) from None
    stored = policy.meta.get("env")
    env_config = None
    if isinstance(stored, dict):
        known = {f.name for f in dataclasses.fields(EnvConfig)}
        try:
            env_config = EnvConfig(**{k: v for k, v in stored.items() if k in known})
        except (ValueError, TypeError) as err:
            raise CLIError(f"{args.policy}: its env settings are invalid: {err}") from None
    env = make_env(_eval_env_config(args, env_config))
    path = os.path.abspath(args.policy)
    stem = os.path.splitext(os.path.basename(path))[0]
    try:
        return _run_eval(args, policy, env, {"policy": path, "method": policy.meta.get("method")},
                         os.path.join(os.path.dirname(path), f"eval_{stem}_{_eval_tag(args)}.json"))
    finally:
        env.close()


def _scene_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative scene seeds, got {text!r}")
    return seeds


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
    train.add_argument("--method", choices=tuple(METHODS), default=None,
                       help="the learner: haco (default) or sac-rs (SAC with reward shaping, no human; its "
                            "settings are the --sac.* flags and it needs --gate.kind none, the default for it)")
    add_config_flags(train)
    drive = sub.add_parser("drive", help="a person copilots in real time (keyboard or joystick)")
    drive.add_argument("--device", choices=("keyboard", "joystick"), default="keyboard")
    drive.add_argument("--resume", metavar="RUN_DIR", help="continue an earlier session")
    add_config_flags(drive)
    ev = sub.add_parser("eval", help="evaluate a checkpoint or a policy file on test scenes without the guardian")
    what = ev.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", help="run folder or <run>/checkpoints/<step> (any haco train run)")
    what.add_argument("--policy", metavar="FILE", help="a policy file (<run>/policy.msgpack of any training run)")
    ev.add_argument("--episodes", type=int, default=None,
                    help="episodes (default: 50, or one per --scene-seeds seed); episode k drives scene k mod n")
    ev.add_argument("--split", choices=("train", "test"), default="test")
    ev.add_argument("--scene-seeds", type=_scene_seeds, metavar="S1,S2,...",
                    help="explicit scene seeds instead of the split's 50")
    ev.add_argument("--out", help="metrics JSON path (default: beside the checkpoint's run / the policy file)")
    group = ev.add_argument_group("env config (EnvConfig; default: the run's settings)")
    for f in dataclasses.fields(_section_classes()["env"]):
        group.add_argument(f"--env.{f.name}", dest=f"env.{f.name}", default=None,
                           metavar=str(f.type).replace("typing.", ""))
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
            if args.episodes is not None and args.episodes < 1:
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
