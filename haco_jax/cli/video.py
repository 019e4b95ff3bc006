"""``haco eval --video DIR``: its flags, their checks and the recording env wrapper
(:mod:`haco_jax.evaluation.video`)."""

from __future__ import annotations

import argparse
from typing import Optional

from haco_jax.cli.outputs import check_output_folder
from haco_jax.config.flags import CLIError


def video_settings(args, prefix: str):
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


def video_env(args, env, prefix: str):
    """``env`` wrapped in a :class:`~haco_jax.evaluation.video.VideoRecorder` when ``--video DIR`` is given."""
    settings = video_settings(args, prefix)
    if settings is None:
        return env
    from haco_jax.evaluation.video import VideoRecorder

    return VideoRecorder(env, settings)


def render_mode(args) -> Optional[str]:
    """The eval env's render mode: frames only when ``--video`` records them."""
    return "rgb_array" if getattr(args, "video", None) else None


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
