"""`DrivingWindow`: a pygame window for a person driving with a keyboard or joystick gate.

It blits the env's ``rgb_array`` frame (``env.render()`` with ``render_mode="rgb_array"``, a uint8
array (H, W, 3)) scaled to ``frame_size`` and draws a HUD panel below it: who is in control,
takeover rates, episode / total intervention cost, safety violations, step, episode, successes,
a paused banner and a status message (e.g. "joystick disconnected"). A coloured frame border shows
control: red = human, green = agent.

Events: the device gates (keyboard / joystick) consume pygame events themselves. With no device
gate (e.g. watching the simulated human), call :meth:`DrivingWindow.process_events` once per frame
to keep the window responsive; it returns True when the window was closed.

Headless: works with ``SDL_VIDEODRIVER=offscreen``; :attr:`DrivingWindow.surface` holds the
drawn pixels. ``DrivingWindow(offscreen=True)`` draws into a plain surface without opening a
display (the HUD of ``haco eval --video``, :mod:`haco_jax.evaluation.video`); :meth:`DrivingWindow.pixels`
reads it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence, Tuple

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

HUMAN_COLOR = (220, 40, 40)
AGENT_COLOR = (40, 180, 70)
PANEL_COLOR = (25, 25, 30)
TEXT_COLOR = (235, 235, 235)
PAUSE_COLOR = (240, 190, 30)
WARN_COLOR = (255, 120, 60)


@dataclass
class HudState:
    """Numbers shown on the HUD. Rates in [0, 1]; costs are summed intervention costs."""

    step: int = 0
    episode: int = 0
    takeover: bool = False
    takeover_rate: float = 0.0
    episode_takeover_rate: float = 0.0
    episode_cost: float = 0.0
    total_cost: float = 0.0
    safety_violations: float = 0.0
    successes: int = 0
    paused: bool = False
    status_message: str = ""
    extra: Mapping[str, object] = field(default_factory=dict)
    left_lines: Optional[Sequence[str]] = None  # replaces the takeover / cost lines (e.g. an evaluation's)

    @classmethod
    def from_gate(cls, gate, takeover: Optional[bool] = None, **kw) -> "HudState":
        """Fill gate-side numbers from a :class:`~haco_jax.human.gate.HumanGate`; ``kw`` adds the
        loop-side ones (``step``, ``safety_violations``, ``successes``, ``extra``...)."""
        base = dict(
            step=gate.total_steps,
            episode=gate.episodes,
            takeover=gate.previous_takeover if takeover is None else bool(takeover),
            takeover_rate=gate.takeover_rate,
            episode_takeover_rate=gate.episode_takeover_rate,
            episode_cost=gate.episode_cost,
            total_cost=gate.total_cost,
            paused=gate.paused,
            status_message=getattr(gate, "status_message", ""),
        )
        base.update(kw)
        return cls(**base)


class DrivingWindow:
    """The driving window.

    Args:
        frame_size: (width, height) in pixels of the scaled env frame.
        hud_height: height of the HUD panel under the frame.
        title: window caption (kept: highway-env's viewer, created on the env's first render,
            renames the window "Highway-env", and :meth:`render` sets it back).
        font_size: HUD font size.
        offscreen: draw into a plain ``pygame.Surface`` (no display, no window, no flip).
    """

    BORDER = 4

    def __init__(
        self,
        frame_size: Tuple[int, int] = (800, 600),
        hud_height: int = 120,
        title: str = "haco-jax: human-AI copilot",
        font_size: int = 22,
        offscreen: bool = False,
    ) -> None:
        pygame.font.init()
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.hud_height = int(hud_height)
        self.size = (self.frame_size[0], self.frame_size[1] + self.hud_height)
        self.offscreen = bool(offscreen)
        self.title = title
        if self.offscreen:
            self.screen = pygame.Surface(self.size)
        else:
            pygame.display.init()
            self.screen = pygame.display.set_mode(self.size)
            pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, font_size)
        self.big_font = pygame.font.Font(None, font_size * 2)
        self.closed = False

    @property
    def surface(self) -> pygame.Surface:
        return self.screen

    def pixels(self) -> np.ndarray:
        """Current window pixels, uint8 (height, width, 3)."""
        return np.transpose(pygame.surfarray.array3d(self.screen), (1, 0, 2)).copy()

    # ------------------------------------------------------------------ drawing
    def _blit_frame(self, frame: Optional[np.ndarray]) -> None:
        fw, fh = self.frame_size
        if frame is None:
            pygame.draw.rect(self.screen, (60, 60, 60), (0, 0, fw, fh))
            txt = self.font.render("no frame", True, TEXT_COLOR)
            self.screen.blit(txt, (fw // 2 - txt.get_width() // 2, fh // 2))
            return
        arr = np.asarray(frame)
        if arr.ndim != 3 or arr.shape[2] < 3:
            raise ValueError(f"expected an (H, W, 3) frame, got {arr.shape}")
        if arr.dtype != np.uint8:
            arr = np.clip(arr, 0, 255).astype(np.uint8)
        surf = pygame.surfarray.make_surface(np.ascontiguousarray(np.transpose(arr[..., :3], (1, 0, 2))))
        if surf.get_size() != (fw, fh):
            surf = pygame.transform.smoothscale(surf, (fw, fh))
        self.screen.blit(surf, (0, 0))

    def _text(self, s: str, pos, color=TEXT_COLOR, font=None) -> None:
        self.screen.blit((font or self.font).render(s, True, color), pos)

    def render(self, frame: Optional[np.ndarray], hud: Optional[HudState] = None) -> None:
        """Draw one frame and the HUD, then flip the display."""
        hud = hud or HudState()
        fw, fh = self.frame_size
        self.screen.fill(PANEL_COLOR)
        self._blit_frame(frame)
        ctrl = HUMAN_COLOR if hud.takeover else AGENT_COLOR
        pygame.draw.rect(self.screen, ctrl, (0, 0, fw, fh), self.BORDER)

        y0, x0, lh = fh + 8, 10, self.font.get_linesize() + 2
        pygame.draw.rect(self.screen, ctrl, (x0, y0, 16, 16))
        self._text("HUMAN in control (takeover)" if hud.takeover else "AGENT in control", (x0 + 24, y0), ctrl)
        col2 = fw // 2
        lines_left = (
            list(hud.left_lines)
            if hud.left_lines is not None
            else [
                f"takeover rate: {100 * hud.takeover_rate:5.1f}%   episode: {100 * hud.episode_takeover_rate:5.1f}%",
                f"intervention cost: episode {hud.episode_cost:.2f}   total {hud.total_cost:.2f}",
                f"safety violations: {hud.safety_violations:g}",
            ]
        )
        lines_right = [f"step {hud.step}   episode {hud.episode}", f"successes: {hud.successes}"]
        lines_right += [f"{k}: {v}" for k, v in hud.extra.items()]
        for i, s in enumerate(lines_left):
            self._text(s, (x0, y0 + (i + 1) * lh))
        for i, s in enumerate(lines_right):
            self._text(s, (col2, y0 + i * lh))
        if hud.status_message:
            self._text(hud.status_message, (x0, y0 + 4 * lh), WARN_COLOR)
        if hud.paused:
            banner = self.big_font.render(
                "PAUSED  (E to resume)" if not hud.status_message else "PAUSED", True, PAUSE_COLOR
            )
            bx = fw // 2 - banner.get_width() // 2
            by = fh // 2 - banner.get_height() // 2
            pygame.draw.rect(
                self.screen, (0, 0, 0), (bx - 10, by - 6, banner.get_width() + 20, banner.get_height() + 12)
            )
            self.screen.blit(banner, (bx, by))
            if hud.status_message:
                msg = self.font.render(hud.status_message, True, WARN_COLOR)
                self.screen.blit(msg, (fw // 2 - msg.get_width() // 2, by + banner.get_height() + 10))
        if self.offscreen:
            return
        if pygame.display.get_caption()[:1] != (self.title,):  # highway-env's viewer sets "Highway-env"
            pygame.display.set_caption(self.title)
        pygame.display.flip()

    def process_events(self) -> bool:
        """Consume pending events (only when no device gate does); True if the window was closed."""
        for ev in pygame.event.get():
            if ev.type == pygame.QUIT or (ev.type == pygame.KEYDOWN and ev.key == pygame.K_ESCAPE):
                self.closed = True
        return self.closed

    def close(self) -> None:
        if not self.offscreen and pygame.display.get_init():
            pygame.display.quit()
        self.closed = True


__all__ = ["DrivingWindow", "HudState"]
