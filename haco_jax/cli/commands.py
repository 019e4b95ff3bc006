"""``haco`` command line: ``train``, ``eval``, ``drive``, ``sweep``, ``plot``.

``haco sweep SPEC`` runs a grid of ``haco train`` trials (methods x variants x seeds, a JSON / TOML
spec, see ``haco_jax/sweep/spec.py``) as Ray tasks (``pip install -e '.[ray]'``; ``--address`` joins a
cluster, else a local Ray starts), skipping finished trials and resuming interrupted ones.

``haco eval --checkpoint RUN_OR_STEP`` evaluates a checkpoint of a ``haco train`` run; ``haco eval
--policy FILE`` a committed policy (``<run>/policy.msgpack``, written by every training run: HACO,
SAC-RS, HG-DAgger, IWR, PPO, SAC-Lag, CQL, GAIL, BC). Both run the deterministic policy without the guardian on
``--split`` (test) or ``--scene-seeds``, with the run's env settings (``--env.<field>`` flags override them).

Every config field is a flag named ``--<section>.<field>``, one section per learner plus ``env``,
``gate`` and ``run`` (all listed at the end), e.g. ``haco train --run.total_steps 2000
--haco.batch_size 256 --gate.style rare-long``. Tuples take comma-separated values
(``--haco.hidden_sizes 64,64``), booleans ``true/false``, optional fields ``none``. A bad flag or
value prints one error line.
``haco <command> --help`` gives each flag a line from its config class's docstring, its allowed
values and its default.

``haco eval ... --video DIR`` also writes one MP4 / GIF per episode with a HUD; ``haco plot
--q-map RUN`` draws what HACO's proxy Q and Q_int learned over the action square.

``haco drive`` opens a window, so it needs a display: without one it stops with an error line.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Iterator
from typing import Optional, Sequence

from haco_jax import exit_codes
from haco_jax.cli.eval import add_eval_parser, cmd_eval
from haco_jax.cli.plot import add_plot_parser, cmd_plot
from haco_jax.cli.sweep import add_sweep_parser, cmd_sweep
from haco_jax.config.flag_help import plain_text
from haco_jax.config.flags import (
    SECTIONS,
    CLIError,
    Parser,
    add_config_flags,
    add_method_flag,
    config_from_args,
)
from haco_jax.jax_setup import configure_dispatch
from haco_jax.runs.restore import RunReadError, load_run_config


# ---------------------------------------------------------------------------------- commands
def missing_display() -> Optional[str]:
    """Why no window can be shown here (``None`` when one can): ``SDL_VIDEODRIVER`` is
    ``offscreen`` / ``dummy``, or, on Linux with no video driver chosen, neither ``DISPLAY`` nor
    ``WAYLAND_DISPLAY`` is set."""
    driver = os.environ.get("SDL_VIDEODRIVER", "")
    if driver.lower() in ("offscreen", "dummy"):
        return f"SDL_VIDEODRIVER={driver} shows no window"
    if (
        not driver
        and sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
    ):
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


def resume_command(run_dir: str, drive: bool = False) -> str:
    """The command that continues the run in ``run_dir``, in the form this process was started
    with: ``make run ARGS="--resume runs/haco"`` under ``make`` (``MAKELEVEL`` set), ``haco train
    --resume ...`` when ``haco`` is on ``PATH``, else ``python -m haco_jax.cli train --resume ...``;
    the folder relative to the working directory when it is below it."""
    import shlex
    import shutil

    rel = os.path.relpath(run_dir)
    path = shlex.quote(rel if not rel.startswith("..") else os.path.abspath(run_dir))
    verb = "drive" if drive else "train"
    if os.environ.get("MAKELEVEL") and not drive:
        return f'make run ARGS="--resume {path}"'
    if shutil.which("haco"):
        return f"haco {verb} --resume {path}"
    return f"{shlex.quote(sys.executable)} -m haco_jax.cli {verb} --resume {path}"


def cmd_train(args, realtime_device: Optional[str] = None) -> int:
    """``haco train`` / ``haco drive``: flags and the run folder are checked (one-line errors)
    before JAX is imported; returns the exit status (:mod:`haco_jax.exit_codes`)."""
    from haco_jax.config import deferred_matmul_dtype, resolve_matmul_dtypes
    from haco_jax.runs.folder import check_run_folder

    with deferred_matmul_dtype():  # resolving "auto" imports JAX: after the checks
        if args.resume:
            run_dir = os.path.abspath(args.resume)
            config = config_from_args(args, load_run_config(run_dir))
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
        check_run_folder(run_dir or os.path.join(config.run.run_root, config.run.name), resume=bool(args.resume))
    except (FileExistsError, FileNotFoundError, PermissionError, RuntimeError, ValueError) as err:
        raise CLIError(str(err)) from None
    configure_dispatch()
    config = resolve_matmul_dtypes(config)
    from haco_jax.loop import Trainer

    window = None
    if realtime_device:  # the window names the project and the run (not highway-env's default)
        from haco_jax.human.display import DrivingWindow

        window = DrivingWindow(title=f"haco-jax: {config.run.name}")
    try:
        trainer = Trainer(config, run_dir=run_dir, resume=bool(args.resume), window=window)
    except (FileExistsError, FileNotFoundError, RuntimeError, ValueError) as err:
        if window is not None:
            window.close()
        raise CLIError(str(err)) from None
    print(f"run folder: {trainer.run_dir.path}", flush=True)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted: continue with  {resume_command(trainer.run_dir.path, drive=bool(realtime_device))}")
        return exit_codes.interrupted_code(trainer.interrupt_signal)
    return exit_codes.FINISHED


def build_parser() -> argparse.ArgumentParser:
    sections = f"\nThe config sections (--<section>.<field>): {', '.join(SECTIONS)}.\n"  # flags.SECTIONS: the one list
    parser = Parser(
        prog="haco", description=plain_text(__doc__) + sections, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", parser_class=Parser)

    def command(name: str, summary: str, usage: Optional[str] = None, epilog: Optional[str] = None):
        description = summary[0].upper() + summary[1:] + "."
        p = sub.add_parser(name, help=summary, description=description, usage=usage, epilog=epilog)
        p.add_argument(
            "--debug",
            action="store_true",
            help="also print the tracebacks behind one-line errors and the libraries' log lines (HACO_DEBUG=1)",
        )
        return p

    train = command(
        "train",
        "train HACO with the simulated human (paper's main experiment by default)",
        "haco train [-h] [--resume RUN_DIR] [--method METHOD] [--<section>.<field> VALUE ...]",
        exit_codes.HELP,
    )
    train.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    add_method_flag(train)
    add_config_flags(train)
    drive = command(
        "drive",
        "a person copilots in real time (keyboard or joystick)",
        "haco drive [-h] [--device {keyboard,joystick}] [--resume RUN_DIR] [--<section>.<field> VALUE ...]",
        exit_codes.HELP,
    )
    drive.add_argument(
        "--device",
        choices=("keyboard", "joystick"),
        default="keyboard",
        help="what the person drives with (default: keyboard; needs a display)",
    )
    drive.add_argument("--resume", metavar="RUN_DIR", help="continue an earlier session")
    add_config_flags(drive)
    add_eval_parser(command)
    add_sweep_parser(command)
    add_plot_parser(command)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one ``haco`` command; returns its exit status (:mod:`haco_jax.exit_codes`). Flags,
    values and paths are checked before JAX or the env is imported (``bench/cli_startup.py``)."""
    from haco_jax.training.signals import RunAborted, protect_stdout

    with protect_stdout():  # `haco train | head -1` still finishes (and saves) its run
        try:
            return _dispatch(argv)
        except (CLIError, RunReadError) as err:  # the library's own errors: one line
            if debug_requested(argv):
                import traceback

                traceback.print_exc()
            print(f"haco: error: {err}", file=sys.stderr)
            return exit_codes.USAGE
        except RunAborted as err:
            print(f"haco: {err}: stopped without saving (the newest checkpoint is kept)", file=sys.stderr)
            return exit_codes.interrupted_code(err.signum)
        except KeyboardInterrupt as err:  # before or after a run's loop: nothing was being trained
            print(f"haco: {err or 'interrupted'}", file=sys.stderr)
            return exit_codes.interrupted_code(getattr(err, "signum", None))


def debug_requested(argv: Optional[Sequence[str]]) -> bool:
    """``--debug`` among the arguments (``argv``, default ``sys.argv[1:]``) or ``HACO_DEBUG`` set."""
    return "--debug" in (sys.argv[1:] if argv is None else argv) or bool(os.environ.get("HACO_DEBUG"))


@contextlib.contextmanager
def quiet_library_logs(debug: bool) -> Iterator[None]:
    """Unless ``debug``, within the block: drop the libraries' own log lines (orbax's absl warnings
    and errors about checkpoint files it cannot read), which the commands turn into one-line reasons."""
    import logging

    logger = logging.getLogger("absl")
    level = logger.level
    if not debug:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def _dispatch(argv: Optional[Sequence[str]]) -> int:
    with quiet_library_logs(debug_requested(argv)):
        return _run_command(build_parser(), argv)


def _run_command(parser: argparse.ArgumentParser, argv: Optional[Sequence[str]]) -> int:
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command == "drive":
        reason = missing_display()
        if reason is not None:
            raise CLIError(
                f"haco drive needs a display for its window, and {reason} "
                "(run it in a desktop session; haco train drives with the simulated human)"
            )
    if args.command == "sweep":  # the trials are subprocesses: no JAX here
        return cmd_sweep(args)
    if args.command == "train":
        return cmd_train(args)
    if args.command == "drive":
        return cmd_train(args, realtime_device=args.device)
    if args.command == "eval":
        if args.episodes is not None and args.episodes < 1:
            raise CLIError("--episodes must be >= 1")
        if args.eval_seed != 0 and not args.stochastic:
            raise CLIError("--eval-seed seeds the sampled actions: give --stochastic with it")
        if args.eval_seed < 0:
            raise CLIError("--eval-seed must be >= 0")
        return cmd_eval(args)  # configures JAX after its checks
    if args.command == "plot":
        return cmd_plot(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
