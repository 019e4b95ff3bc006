"""``haco eval``: the deterministic (``--stochastic``: the sampled) policy of a checkpoint (any run
folder) or of a policy file, without the guardian, on the test split, the train split or explicit
scene seeds; the metrics are printed and written as JSON beside the run / the policy file."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from typing import Any, Optional

from haco_jax.config.flags import CLIError, config_from_args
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


def _video_settings(args, prefix: str):
    """The :class:`~haco_jax.evaluation.video.VideoSettings` of ``--video DIR`` (None without it); the
    settings and a writable ``DIR`` are checked here, before any episode (one-line errors)."""
    if not getattr(args, "video", None):
        return None
    from haco_jax.evaluation.video import VideoSettings

    try:
        settings = VideoSettings(
            directory=args.video,
            fps=args.video_fps,
            every=args.video_every,
            width=args.video_width,
            fmt=args.video_format,
            episodes=args.video_episodes,
            prefix=prefix,
        )
    except ValueError as err:
        raise CLIError(str(err)) from None
    check_output_folder(args.video, "--video")
    return settings


def _video_env(args, env, prefix: str):
    """``env`` wrapped in a :class:`~haco_jax.evaluation.video.VideoRecorder` when ``--video DIR`` is given."""
    settings = _video_settings(args, prefix)
    if settings is None:
        return env
    from haco_jax.evaluation.video import VideoRecorder

    return VideoRecorder(env, settings)


def check_output_folder(folder: str, flag: str) -> None:
    """``folder`` (given as ``flag``, made on demand), or the nearest folder above it that exists,
    must be a writable folder: a one-line :class:`CLIError` otherwise, before any work."""
    from haco_jax.runs.folder import check_writable

    existing = os.path.abspath(folder)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise CLIError(f"{flag} {folder}: {existing} is a file, not a folder")
    try:
        check_writable(existing, f"; give {flag} a writable place")
    except PermissionError as err:
        raise CLIError(f"{flag} {folder}: {err}") from None


def check_output_file(path: str, flag: str = "--out") -> None:
    """The file ``path`` (given as ``flag``; default outputs: ``flag`` names where to put them
    instead) can be written: its folder exists and is writable, and it is not a folder itself."""
    from haco_jax.runs.folder import check_writable

    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        raise CLIError(f"{path} is a folder; give {flag} a file path")
    if not os.path.isdir(folder):
        raise CLIError(f"{flag} {path}: its folder {folder} does not exist")
    try:
        check_writable(folder, f"; give {flag} a path somewhere writable")
    except PermissionError as err:
        raise CLIError(f"cannot write {os.path.basename(path)}: {err}") from None


def render_mode(args) -> Optional[str]:
    """The eval env's render mode: frames only when ``--video`` records them."""
    return "rgb_array" if getattr(args, "video", None) else None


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
    env = _video_env(args, env, prefix)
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
    _video_settings(args, f"{os.path.basename(run_dir)}_")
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
    _video_settings(args, f"{os.path.basename(os.path.dirname(path))}_")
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


def add_video_flags(ev: argparse.ArgumentParser) -> None:
    """``haco eval``'s ``--video*`` flags (:mod:`haco_jax.evaluation.video`)."""
    from haco_jax.evaluation.video import FORMATS

    ev.add_argument("--video", metavar="DIR", help="write one video per evaluated episode into DIR, with a HUD")
    ev.add_argument(
        "--video-fps",
        type=float,
        default=None,
        metavar="FPS",
        help="playback frames per second (default: real time, the policy rate / --video-every)",
    )
    ev.add_argument("--video-every", type=int, default=1, metavar="N", help="keep every N-th step's frame (default 1)")
    ev.add_argument("--video-width", type=int, default=400, metavar="PX", help="frame width in pixels (default 400)")
    ev.add_argument(
        "--video-format",
        choices=FORMATS,
        default="auto",
        help="mp4 (needs imageio-ffmpeg), gif, or auto: mp4 where imageio-ffmpeg is installed (default)",
    )
    ev.add_argument(
        "--video-episodes", type=int, default=None, metavar="N", help="record only the first N episodes (default: all)"
    )
