"""``haco plot``: ``curves.png`` of a run folder (:mod:`haco_jax.evaluation.plotting`), or
``--q-map``: what a HACO run's proxy Q and Q_int learned over the action square
(:mod:`haco_jax.evaluation.qmap`, the run read by :func:`haco_jax.runs.restore.load_haco_state`)."""

from __future__ import annotations

import argparse
import dataclasses
import os
from typing import Optional

from haco_jax.cli.outputs import check_output_file
from haco_jax.config.flags import CLIError


def cmd_plot(args) -> int:
    if args.q_map is not None:
        return cmd_q_map(args)
    if args.run_dir is None:
        raise CLIError("haco plot needs a RUN_DIR or --q-map RUN_OR_STEP")
    check_output_file(os.path.join(args.run_dir, "curves.png"), "RUN_DIR")
    from haco_jax.evaluation.plotting import plot_run

    try:
        print(plot_run(args.run_dir))
    except FileNotFoundError as err:
        raise CLIError(str(err)) from None
    return 0


def add_q_map_flags(plot: argparse.ArgumentParser) -> None:
    """``haco plot``'s ``--q-map`` flags (:mod:`haco_jax.evaluation.qmap`)."""
    plot.add_argument(
        "--q-map",
        metavar="RUN_OR_STEP",
        help="a HACO run folder with a checkpoint (or <run>/checkpoints/<step>): draw min proxy Q and "
        "Q_int over the action square for states of one test episode",
    )
    plot.add_argument("--out", help="the Q-map image (default: <run>/qmap.png)")
    plot.add_argument("--states", type=int, default=4, metavar="K", help="states of the episode to draw (default 4)")
    plot.add_argument(
        "--scene-seed",
        type=int,
        default=None,
        metavar="S",
        help="the test scene seed (default: the test split's first)",
    )
    plot.add_argument("--grid", type=int, default=41, metavar="N", help="N x N actions per map (default 41)")


def cmd_q_map(args) -> int:
    """``haco plot --q-map RUN_OR_STEP [--out FILE] [--states K] [--scene-seed S] [--grid N]``:
    the flags, the run (a HACO one, with a checkpoint) and a writable ``--out`` are checked first,
    one line each; then JAX, the env and the episode."""
    from haco_jax.config import deferred_matmul_dtype
    from haco_jax.jax_setup import configure_dispatch
    from haco_jax.runs.folder import CRITICS_FILE, POLICY_FILE
    from haco_jax.runs.restore import check_checkpoint, checkpoint_location, load_run_config

    if args.states < 1 or args.grid < 2:
        raise CLIError("--states must be >= 1 and --grid >= 2")
    run_dir, step = checkpoint_location(args.q_map)
    with deferred_matmul_dtype():
        config = load_run_config(run_dir)
    if config.method != "haco":
        raise CLIError(f"{run_dir} is a {config.method} run: the Q map needs HACO's proxy Q and Q_int")
    if not check_checkpoint(run_dir, step):
        missing = [n for n in (POLICY_FILE, CRITICS_FILE) if not os.path.isfile(os.path.join(run_dir, n))]
        if missing:
            raise CLIError(
                f"{run_dir} keeps no checkpoints/ and no {' or '.join(missing)}: the Q map needs the final actor "
                f"and critics (runs written before critics.msgpack existed keep only policy.msgpack); rerun the run "
                f"(haco train with the settings of its config.json) to make them"
            )
    out = args.out or os.path.join(run_dir, "qmap.png")
    check_output_file(out)
    changes: dict = {"split": "test"}
    if args.scene_seed is not None:
        changes["scene_seeds"] = (int(args.scene_seed),)
    try:
        env_config = dataclasses.replace(config.env, **changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None
    configure_dispatch()
    from haco_jax.envs import make_env
    from haco_jax.evaluation.qmap import q_map_figure
    from haco_jax.runs.restore import load_haco_state
    from haco_jax.training.setup import default_gate

    env = make_env(env_config)
    try:
        dims = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
        config, state, run_dir, step = load_haco_state(args.q_map, *dims)
        scene: Optional[int] = env.unwrapped.env_config.seeds[0]
        title = f"{os.path.basename(run_dir)} at step {step}, test scene {scene}"
        result = q_map_figure(state, env, default_gate(config), out, args.states, args.grid, 0, title)
    finally:
        env.close()
    picked = result["states"]
    steps = ", ".join(f"{int(t)}{'*' if h else ''}" for t, h in zip(picked["step"], picked["takeover"]))
    print(f"states at episode steps {steps} (* = takeover) of {result['episode_steps']}")
    print(f"wrote {out}")
    return 0


def add_plot_parser(command) -> None:
    """The ``haco plot`` subcommand (as :func:`haco_jax.cli.eval.add_eval_parser` for eval)."""
    plot = command(
        "plot",
        "write curves.png of a run, or the proxy-Q map of a HACO checkpoint",
        "haco plot [-h] RUN_DIR | --q-map RUN_OR_STEP [--out FILE] [--states K] [--scene-seed S] [--grid N]",
    )
    plot.add_argument("run_dir", nargs="?", help="a run folder (with metrics.csv): writes its curves.png")
    add_q_map_flags(plot)
