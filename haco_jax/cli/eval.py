"""``haco eval``: the deterministic (``--stochastic``: the sampled) policy of a checkpoint (any run
folder) or of a policy file, without the guardian, on the test split, the train split or explicit
scene seeds; the metrics are printed and written as JSON beside the run / the policy file."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from typing import Any

from haco_jax.cli.outputs import check_output_file
from haco_jax.cli.video import add_video_flags, render_mode, video_env, video_settings
from haco_jax.config.flags import CLIError, add_config_flags, config_from_args, section_classes
from haco_jax.evaluation.rollout import TEST_KEYS
from haco_jax.runs.restore import check_checkpoint, checkpoint_location, load_run_config, restore_checkpoint

EVAL_PRINT_KEYS = (*TEST_KEYS, "episodes")


def _eval_env_config(args, env_config):
    """The env settings of an evaluation: ``env_config`` with ``--env.*`` flags, the split and
    any ``--scene-seeds`` applied."""
    from haco_jax.config import ExperimentConfig
    from haco_jax.config.env import EnvConfig

    env_config = env_config if env_config is not None else EnvConfig()
    env_config = config_from_args(args, ExperimentConfig(env=env_config)).env
    changes: dict[str, Any] = {"split": args.split}
    if args.scene_seeds is not None:
        changes["scene_seeds"] = args.scene_seeds
    try:
        return dataclasses.replace(env_config, **changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _run_eval(args, state, env, extra: dict, default_out: str, prefix: str = "") -> int:
    """Evaluate the deterministic (``--stochastic``: sampled) policy of ``state`` on ``env``; write
    and print the metrics (and with ``--video DIR`` one video per episode, file names starting with ``prefix``)."""
    from haco_jax.evaluation.rollout import evaluate, haco_policy

    episodes = (
        args.episodes if args.episodes is not None else (len(args.scene_seeds) if args.scene_seeds is not None else 50)
    )
    obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    if (state.obs_dim, state.act_dim) != (obs_dim, act_dim):
        raise CLIError(
            f"the policy takes {state.obs_dim} observations and gives {state.act_dim} actions "
            f"but this env has {obs_dim} and {act_dim} (set the env flags it was trained with, "
            f"e.g. --env.lidar_beams)"
        )
    env_config = env.unwrapped.env_config
    env = video_env(args, env, prefix)
    stochastic, eval_seed = args.stochastic, args.eval_seed
    result = evaluate(haco_policy(state, deterministic=not stochastic, seed=eval_seed), env, episodes)
    if getattr(env, "paths", None) is not None:
        result["videos"] = list(env.paths)
    result.update(
        {
            "split": args.split,
            "scene_seeds": list(env_config.seeds),
            "crash_terminates": env_config.crash_terminates,
            "actions": "sampled" if stochastic else "mode",
            **({"eval_seed": eval_seed} if stochastic else {}),
            **extra,
        }
    )
    out = args.out or default_out
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps({k: result[k] for k in EVAL_PRINT_KEYS}, indent=2))
    print(f"wrote {out}")
    for path in result.get("videos", []):
        print(f"wrote {path}")
    return 0


def _eval_tag(args) -> str:
    """The default output file's tag: the scenes, and ``_stochastic<seed>`` for sampled actions."""
    scenes = args.split if args.scene_seeds is None else "seeds"
    return f"{scenes}_stochastic{args.eval_seed}" if args.stochastic else scenes


def cmd_eval(args) -> int:
    """``haco eval``: every check it can make (paths, flags, the checkpoint or policy file being
    there, writable outputs) comes first, one line each; then JAX, the env and the episodes. A
    run folder without checkpoints (a committed one) is evaluated from its ``policy.msgpack``."""
    from haco_jax.config import deferred_matmul_dtype
    from haco_jax.runs.folder import POLICY_FILE

    if args.policy is not None:
        return cmd_eval_policy(args)
    run_dir, step = checkpoint_location(args.checkpoint)
    with deferred_matmul_dtype():  # resolving "auto" imports JAX: after the checks
        env_config = _eval_env_config(args, load_run_config(run_dir).env)
    if not check_checkpoint(run_dir, step):
        policy = os.path.join(run_dir, POLICY_FILE)
        if not os.path.isfile(policy):
            raise CLIError(
                f"{run_dir} has no checkpoint (no checkpoints/<step>/) and no {POLICY_FILE}: nothing to evaluate; "
                f"train it (haco train --resume {run_dir}) or evaluate a policy file with --policy FILE"
            )
        print(f"{run_dir} keeps no checkpoints/ (a committed run folder): evaluating its final policy {policy}")
        args.policy = policy
        return cmd_eval_policy(args)
    check_output_file(args.out or os.path.join(run_dir, f"eval_{_eval_tag(args)}.json"))
    video_settings(args, f"{os.path.basename(run_dir)}_")
    from haco_jax.envs import make_env
    from haco_jax.jax_setup import configure_dispatch

    configure_dispatch()
    env = make_env(env_config, render_mode=render_mode(args))
    try:
        dims = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
        _, state, run_dir, step = restore_checkpoint(args.checkpoint, *dims)
        return _run_eval(
            args,
            state,
            env,
            {"checkpoint_step": step, "run_dir": run_dir},
            os.path.join(run_dir, f"eval_step{step}_{_eval_tag(args)}.json"),
            f"{os.path.basename(run_dir)}_",
        )
    finally:
        env.close()


def cmd_eval_policy(args) -> int:
    """``haco eval --policy FILE``: a committed policy (:mod:`haco_jax.runs.policy_file`). The file's
    presence and the outputs are checked before JAX is imported, its decoding before the env."""
    path = os.path.abspath(args.policy)
    if not os.path.isfile(path):
        raise CLIError(f"{args.policy}: no such policy file")
    stem = os.path.splitext(os.path.basename(path))[0]
    check_output_file(args.out or os.path.join(os.path.dirname(path), f"eval_{stem}_{_eval_tag(args)}.json"))
    video_settings(args, f"{os.path.basename(os.path.dirname(path))}_")
    from haco_jax.jax_setup import configure_dispatch

    configure_dispatch()
    from haco_jax.envs import make_env
    from haco_jax.runs.policy_file import PolicyFileError, load_policy, stored_env_config

    try:
        policy = load_policy(args.policy)
    except PolicyFileError as err:
        raise CLIError(str(err)) from None
    try:
        env_config = stored_env_config(policy)
    except (ValueError, TypeError) as err:
        raise CLIError(f"{args.policy}: its env settings are invalid: {err}") from None
    env = make_env(_eval_env_config(args, env_config), render_mode=render_mode(args))
    try:
        return _run_eval(
            args,
            policy,
            env,
            {"policy": path, "method": policy.meta.get("method")},
            os.path.join(os.path.dirname(path), f"eval_{stem}_{_eval_tag(args)}.json"),
            f"{os.path.basename(os.path.dirname(path))}_",
        )
    finally:
        env.close()


def scene_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative scene seeds, got {text!r}")
    return seeds


def add_eval_parser(command) -> None:
    """The ``haco eval`` subcommand (``command(name, summary, usage)`` adds one, as
    :func:`haco_jax.cli.commands.build_parser` makes them)."""
    ev = command(
        "eval",
        "evaluate a checkpoint or a policy file on test scenes without the guardian",
        "haco eval [-h] (--checkpoint RUN_OR_STEP | --policy FILE) [--episodes N] [--split {train,test}]\n"
        "                 [--scene-seeds S1,S2,...] [--stochastic [--eval-seed S]] [--out OUT]\n"
        "                 [--env.<field> VALUE ...]",
    )
    what = ev.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--checkpoint", metavar="RUN_OR_STEP", help="run folder or <run>/checkpoints/<step> (any haco train run)"
    )
    what.add_argument("--policy", metavar="FILE", help="a policy file (<run>/policy.msgpack of any training run)")
    ev.add_argument(
        "--episodes",
        type=int,
        default=None,
        metavar="N",
        help="episodes (default: 50, or one per --scene-seeds seed); episode k drives scene k mod n",
    )
    ev.add_argument(
        "--split", choices=("train", "test"), default="test", help="the 50 scenes to evaluate on (default: test)"
    )
    ev.add_argument(
        "--scene-seeds", type=scene_seeds, metavar="S1,S2,...", help="explicit scene seeds instead of the split's 50"
    )
    ev.add_argument(
        "--stochastic",
        action="store_true",
        help="sample each action from the policy (as the official HACO release evaluates) instead of its mode",
    )
    ev.add_argument("--eval-seed", type=int, default=0, metavar="S", help="the sampling key's seed (--stochastic)")
    ev.add_argument("--out", help="metrics JSON path (default: beside the checkpoint's run / the policy file)")
    add_video_flags(ev)
    add_config_flags(
        ev,
        {"env": section_classes()["env"]},
        show_defaults=False,
        titles={"env": "env config (EnvConfig; default: the run's settings)"},
    )
