"""`KeyboardGate`: a person takes over with the keyboard (pygame).

Keys (held keys are tracked from KEYDOWN / KEYUP events, so synthetic events work too):

=================  ==========================================================================
W / Up             throttle (``kb_throttle``) -- takes over while held
S / Down           brake (``kb_brake``) -- takes over while held
A / Left           steer left: steering moves by ``kb_steer_increment`` per step -- takes over
D / Right          steer right (same)
(no steering key)  steering decays toward 0 by ``kb_steer_decay`` per step
Space              toggle a sticky takeover (hold control without pressing keys)
E                  toggle pause (the loop stops stepping the env)
Esc / window close set ``quit_requested`` (the loop saves a checkpoint and quits)
=================  ==========================================================================

Sign convention: left -> negative steering (a left turn in highway-env's screen frame);
``kb_invert_steer`` flips it. Acceleration is ``kb_throttle`` / ``kb_brake`` / 0 (coast).

Key events reach the focused pygame window, so use it with a
:class:`~haco_jax.human.display.DrivingWindow`. The gate calls ``pygame.event.get()`` itself on
every ``step`` / ``poll``; nothing else should consume events.
"""

from __future__ import annotations

import os
from typing import Optional

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from haco_jax.config.gate import GateConfig  # noqa: E402
from haco_jax.human.gate import HumanGate  # noqa: E402

THROTTLE_KEYS = (pygame.K_w, pygame.K_UP)
BRAKE_KEYS = (pygame.K_s, pygame.K_DOWN)
LEFT_KEYS = (pygame.K_a, pygame.K_LEFT)
RIGHT_KEYS = (pygame.K_d, pygame.K_RIGHT)
DRIVE_KEYS = THROTTLE_KEYS + BRAKE_KEYS + LEFT_KEYS + RIGHT_KEYS


class KeyboardGate(HumanGate):
    """Keyboard takeover gate.

    Args:
        config: :class:`GateConfig` (``kb_*`` fields); default ``GateConfig()``.
        cost_fn: the intervention cost (``HACOConfig.cost_fn``): a name or a callable.

    Attributes: ``held`` (set of held key codes), ``sticky`` (space toggle), ``steer`` (current
    steering command in [-1, 1]).

    Not replayable (``replayable = False``: a person's decisions cannot be replayed); its
    :meth:`state_dict` holds only the base statistics, so a resumed run keeps their totals.
    """

    replayable = False

    def __init__(self, config: Optional[GateConfig] = None, cost_fn="cosine") -> None:
        cfg = config if config is not None else GateConfig(kind="keyboard")
        super().__init__(cost_fn)
        self.config = cfg
        if not pygame.display.get_init():
            pygame.display.init()
        self.held: set[int] = set()
        self.sticky = False
        self.steer = 0.0

    # ------------------------------------------------------------------ events
    def _handle(self, ev) -> None:
        if ev.type == pygame.QUIT:
            self.quit_requested = True
        elif ev.type == pygame.KEYDOWN:
            key = ev.key
            if key == pygame.K_ESCAPE:
                self.quit_requested = True
            elif key == pygame.K_SPACE:
                self.sticky = not self.sticky
            elif key == pygame.K_e:
                self._paused = not self._paused
                self.status_message = "paused (E to resume)" if self._paused else ""
            elif key in DRIVE_KEYS:
                self.held.add(key)
        elif ev.type == pygame.KEYUP:
            self.held.discard(ev.key)
        elif ev.type == getattr(pygame, "WINDOWFOCUSLOST", -1):
            self.held.clear()  # KEYUPs are lost while unfocused

    def poll(self) -> None:
        if not pygame.display.get_init():
            return
        for ev in pygame.event.get():
            self._handle(ev)

    # ------------------------------------------------------------------ decision
    def _any(self, keys) -> bool:
        return any(k in self.held for k in keys)

    def _decide(self, obs, agent_action, env):
        cfg = self.config
        self.poll()
        left, right = self._any(LEFT_KEYS), self._any(RIGHT_KEYS)
        direction = (1.0 if right else 0.0) - (1.0 if left else 0.0)
        if cfg.kb_invert_steer:
            direction = -direction
        if direction != 0.0:
            self.steer = float(np.clip(self.steer + direction * cfg.kb_steer_increment, -1.0, 1.0))
        else:
            mag = max(abs(self.steer) - cfg.kb_steer_decay, 0.0)
            self.steer = float(np.copysign(mag, self.steer))
        if self._any(BRAKE_KEYS):
            accel = cfg.kb_brake
        elif self._any(THROTTLE_KEYS):
            accel = cfg.kb_throttle
        else:
            accel = 0.0
        takeover = (self.sticky or self._any(DRIVE_KEYS)) and not self._paused
        action = np.array([accel, self.steer], np.float32)
        return takeover, action, {"sticky": self.sticky, "keys": sorted(self.held)}

    def _reset(self, env) -> None:
        self.steer = 0.0

    def close(self) -> None:
        self.held.clear()


__all__ = ["KeyboardGate"]
