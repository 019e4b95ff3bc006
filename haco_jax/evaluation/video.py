"""Videos of evaluated episodes (``haco eval --video DIR``): one file per episode with a HUD.

:class:`VideoRecorder` is a gymnasium wrapper around an env made with ``render_mode="rgb_array"``
(SafeDriving renders offscreen with ``SDL_VIDEODRIVER=offscreen``). It grabs ``env.render()``
(uint8 ``(H, W, 3)``) on the reset and on every ``every``-th step and on the episode's last step,
scales it to ``width`` pixels (aspect kept, both sides even) and draws the HUD panel of the
person's driving window under it (:class:`haco_jax.human.display.DrivingWindow`, drawn
offscreen: one source for both): speed [m/s], route completion, the episode's cost and
collisions, and whether it arrived. At the episode's end it writes
``<dir>/episode<k>_scene<seed>.<ext>``: an MP4 (H.264 through ``imageio-ffmpeg``, the ``video``
extra) or a GIF (Pillow, always available); ``fmt="auto"`` picks MP4 when ``imageio-ffmpeg``
imports, else GIF.

Frames per episode: ``1 + floor(T / every)`` for an episode of ``T`` steps, plus one when ``T``
is not a multiple of ``every`` (the last step). Played at ``fps`` frames per second (default: the
env's policy rate divided by ``every``, i.e. real time).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Optional

import gymnasium as gym
import numpy as np

FORMATS = ("auto", "mp4", "gif")
HUD_HEIGHT = 66  # [px] under the frame: the control line and three text lines at font size 17


def ffmpeg_available() -> bool:
    """Whether ``imageio-ffmpeg`` (and so MP4 writing) is installed."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_format(fmt: str) -> str:
    """``"mp4"`` or ``"gif"`` for ``fmt`` in :data:`FORMATS` (``auto``: MP4 where ffmpeg is present)."""
    if fmt not in FORMATS:
        raise ValueError(f"video format {fmt!r} is invalid: expected one of {FORMATS}")
    if fmt == "auto":
        return "mp4" if ffmpeg_available() else "gif"
    if fmt == "mp4" and not ffmpeg_available():
        raise ValueError("MP4 videos need imageio-ffmpeg (pip install -e '.[video]'); use --video-format gif")
    return fmt


@dataclasses.dataclass(frozen=True)
class VideoSettings:
    """How episodes are recorded.

    Attributes:
        directory: folder of the video files (created).
        fps: playback frames per second; ``None``: the env's policy rate / ``every`` (real time).
        every: keep the frame of every ``every``-th env step (frame skip; GIFs stay small).
        width: frame width [px] (the env's view is scaled, aspect kept; even sides).
        fmt: ``auto``, ``mp4`` or ``gif`` (:func:`resolve_format`).
        episodes: record only the first ``episodes`` episodes (``None``: all).
        prefix: file name prefix.
    """

    directory: str
    fps: Optional[float] = None
    every: int = 1
    width: int = 400
    fmt: str = "auto"
    episodes: Optional[int] = None
    prefix: str = ""

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"video every={self.every} is invalid: expected >= 1")
        if not 32 <= self.width <= 4096:
            raise ValueError(f"video width={self.width} is invalid: expected 32..4096 pixels")
        if self.fps is not None and not 0 < self.fps <= 240:
            raise ValueError(f"video fps={self.fps} is invalid: expected (0, 240]")
        if self.episodes is not None and self.episodes < 0:
            raise ValueError(f"video episodes={self.episodes} is invalid: expected >= 0")
        resolve_format(self.fmt)


def hud_lines(stats: dict) -> list[str]:
    """The HUD's three left lines for the running episode ``stats`` (speed, route, cost, arrival)."""
    arrived = "ARRIVED" if stats["arrived"] else ("off road" if stats["out_of_road"] else "driving")
    return [
        f"speed {stats['speed']:.1f} m/s  route {100 * stats['route_completion']:.0f}%",
        f"cost {stats['cost']:g}  collisions {stats['collisions']}",
        f"success: {arrived}",
    ]


class VideoRecorder(gym.Wrapper):
    """Records each episode of ``env`` to a video file (see the module docstring).

    Attributes:
        paths: the files written so far, in episode order.
        frame_counts: frames of each written file.
    """

    def __init__(self, env: gym.Env, settings: VideoSettings):
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError(f"VideoRecorder needs an env with render_mode='rgb_array', got {env.render_mode!r}")
        self.settings = settings
        self.fmt = resolve_format(settings.fmt)
        os.makedirs(settings.directory, exist_ok=True)
        self.paths: list[str] = []
        self.frame_counts: list[int] = []
        self.episode = -1
        self.frames: list[np.ndarray] = []
        self.stats: dict = {}
        self._canvas = None

    # ------------------------------------------------------------------------------ gym API
    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.episode += 1
        self.frames, self.t = [], 0
        scene = int(info.get("scene_seed", kwargs.get("seed") or 0))
        self.stats = {"speed": 0.0, "route_completion": 0.0, "cost": 0.0, "collisions": 0, "arrived": False,
                      "out_of_road": False, "scene_seed": scene}  # fmt: skip
        self._update_stats(info)
        if self.recording:
            self.frames.append(self._frame())
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        self.stats["cost"] += float(info.get("cost", 0.0))
        self.stats["collisions"] += int(bool(info.get("crashed", False)))
        self._update_stats(info)
        done = terminated or truncated
        if self.recording and (self.t % self.settings.every == 0 or done):
            self.frames.append(self._frame())
        if done and self.recording:
            self._write()
        return obs, reward, terminated, truncated, info

    @property
    def recording(self) -> bool:
        n = self.settings.episodes
        return self.episode >= 0 and (n is None or self.episode < n)

    # ------------------------------------------------------------------------------ frames
    def _update_stats(self, info: dict) -> None:
        s = self.stats
        s["speed"] = float(info.get("speed", s["speed"]))
        s["route_completion"] = float(info.get("route_completion", s["route_completion"]))
        s["collisions"] = int(info.get("collisions", s["collisions"]))
        s["arrived"] = bool(info.get("arrived", False))
        s["out_of_road"] = bool(info.get("out_of_road", False))

    def _frame(self) -> np.ndarray:
        """The current view with the HUD: uint8 ``(h + HUD_HEIGHT, width, 3)``, even sides."""
        from haco_jax.human.display import DrivingWindow, HudState

        view = np.asarray(self.env.render())
        if self._canvas is None:
            width = self.settings.width - self.settings.width % 2
            height = max(2, int(round(view.shape[0] * width / view.shape[1])))
            height -= height % 2
            self._canvas = DrivingWindow((width, height), hud_height=HUD_HEIGHT, font_size=17, offscreen=True)
        hud = HudState(
            step=self.t,
            episode=self.episode,
            successes=int(self.stats["arrived"]),
            left_lines=hud_lines(self.stats),
            extra={"scene": self.stats["scene_seed"]},
        )
        self._canvas.render(view, hud)
        return self._canvas.pixels()

    def _write(self) -> None:
        import imageio.v2 as imageio

        s = self.settings
        fps = s.fps if s.fps is not None else self.env.metadata.get("render_fps", 10) / s.every
        name = f"{s.prefix}episode{self.episode:03d}_scene{self.stats['scene_seed']}.{self.fmt}"
        path = os.path.join(s.directory, name)
        if self.fmt == "gif":  # Pillow: duration per frame in ms, loop forever
            imageio.mimwrite(path, self.frames, format="GIF", duration=1000.0 / fps, loop=0)
        else:
            imageio.mimwrite(path, self.frames, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=2)
        self.paths.append(path)
        self.frame_counts.append(len(self.frames))
        self.frames = []


__all__ = ["FORMATS", "VideoRecorder", "VideoSettings", "ffmpeg_available", "hud_lines", "resolve_format"]
