"""`JoystickGate`: a person takes over with a joystick, gamepad or steering wheel (pygame).

Axis and button state are kept from pygame events (JOYAXISMOTION, JOYBUTTONDOWN/UP), so
synthetic events drive it in tests exactly like a device. When a real device is opened its current
axis positions seed the state (pedals that rest at -1 would otherwise read 0 until moved).

Mapping (``GateConfig.joy_*``):

* steering = dead_zone(±axis[joy_steer_axis])
* with ``joy_brake_axis == -1``: acceleration = dead_zone(±axis[joy_throttle_axis]) (bipolar stick)
* otherwise acceleration = pedal(throttle) - pedal(brake), where ``pedal`` maps [-1, 1] -> [0, 1]
  when ``joy_pedals_rest_at_minus_one`` (else clips at 0) and then applies the dead-zone.
* ``dead_zone(v) = sign(v) * max(|v| - dz, 0) / (1 - dz)`` (continuous, full range kept).

Takeover while the takeover button (paddle) is held **or** any mapped axis is deflected beyond the
dead-zone. ``joy_pause_button`` (and key E) toggles pause; Esc / window close sets
``quit_requested``.

Disconnection never crashes: with no device at start, or after JOYDEVICEREMOVED, the gate is
``paused`` with a ``status_message``; JOYDEVICEADDED reconnects and resumes (a user pause stays).
While paused the decision is "no takeover" -- the loop should not step the env (see ``gate.py``).
"""

from __future__ import annotations

import os
from typing import Optional

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from haco_jax.config.gate import GateConfig  # noqa: E402
from haco_jax.human.gate import HumanGate  # noqa: E402

DISCONNECTED_MESSAGE = "Joystick disconnected - reconnect it to resume"
NO_DEVICE_MESSAGE = "No joystick found - connect one to start"


def dead_zone(v: float, dz: float) -> float:
    """Remove a symmetric dead-zone ``dz`` in [0, 1) and rescale to the full [-1, 1] range."""
    v = float(np.clip(v, -1.0, 1.0))
    mag = max(abs(v) - dz, 0.0) / (1.0 - dz)
    return float(np.copysign(mag, v)) if mag > 0 else 0.0


class JoystickGate(HumanGate):
    """Joystick / wheel takeover gate.

    Args:
        config: :class:`GateConfig` (``joy_*`` fields); default ``GateConfig()``.
        cost_fn: the intervention cost (``HACOConfig.cost_fn``): a name or a callable.

    Attributes: ``connected`` (bool), ``axes`` (dict axis -> raw value), ``buttons`` (set of held
    buttons), ``joystick`` (the pygame Joystick or None when the device is only known from events).

    Not replayable (``replayable = False``: a person's decisions cannot be replayed); its
    :meth:`state_dict` holds only the base statistics, so a resumed run keeps their totals.
    """

    replayable = False

    def __init__(self, config: Optional[GateConfig] = None, cost_fn="cosine") -> None:
        cfg = config if config is not None else GateConfig(kind="joystick")
        super().__init__(cost_fn)
        self.config = cfg
        if not pygame.display.get_init():
            pygame.display.init()
        pygame.joystick.init()
        self.axes: dict[int, float] = {}
        self.buttons: set[int] = set()
        self.joystick = None
        self.connected = False
        self._user_paused = False
        if pygame.joystick.get_count() > cfg.joy_device_index:
            self._open(cfg.joy_device_index)
        else:
            self.status_message = NO_DEVICE_MESSAGE

    # ------------------------------------------------------------------ device
    def _open(self, device_index: int) -> None:
        self.axes.clear()
        self.buttons.clear()
        try:
            js = pygame.joystick.Joystick(device_index)
            js.init()
            self.joystick = js
            for i in range(js.get_numaxes()):
                self.axes[i] = float(js.get_axis(i))
        except pygame.error:
            # Known only from an event (or it vanished again): keep state from events.
            self.joystick = None
        self.connected = True
        self.status_message = "paused (E to resume)" if self._user_paused else ""

    def _disconnect(self) -> None:
        self.connected = False
        self.joystick = None
        self.axes.clear()
        self.buttons.clear()
        self.status_message = DISCONNECTED_MESSAGE

    def _ours(self, ev) -> bool:
        if self.joystick is None:
            return True
        iid = getattr(ev, "instance_id", None)
        try:
            return iid is None or iid == self.joystick.get_instance_id()
        except pygame.error:
            return True

    @property
    def paused(self) -> bool:
        return self._user_paused or not self.connected

    def _toggle_pause(self) -> None:
        self._user_paused = not self._user_paused
        if self.connected:
            self.status_message = "paused (E to resume)" if self._user_paused else ""

    # ------------------------------------------------------------------ events
    def _handle(self, ev) -> None:
        cfg = self.config
        t = ev.type
        if t == pygame.QUIT:
            self.quit_requested = True
        elif t == pygame.KEYDOWN:
            if ev.key == pygame.K_ESCAPE:
                self.quit_requested = True
            elif ev.key == pygame.K_e:
                self._toggle_pause()
        elif t == pygame.JOYDEVICEREMOVED:
            if self._ours(ev):
                self._disconnect()
        elif t == pygame.JOYDEVICEADDED:
            if not self.connected:
                self._open(getattr(ev, "device_index", cfg.joy_device_index))
        elif t == pygame.JOYAXISMOTION:
            if self.connected and self._ours(ev):
                self.axes[int(ev.axis)] = float(ev.value)
        elif t == pygame.JOYBUTTONDOWN:
            if self.connected and self._ours(ev):
                if ev.button == cfg.joy_pause_button:
                    self._toggle_pause()
                else:
                    self.buttons.add(int(ev.button))
        elif t == pygame.JOYBUTTONUP:
            if self._ours(ev):
                self.buttons.discard(int(ev.button))

    def poll(self) -> None:
        if not pygame.display.get_init():
            return
        for ev in pygame.event.get():
            self._handle(ev)

    # ------------------------------------------------------------------ mapping
    def _axis(self, idx: int, invert: bool) -> float:
        v = self.axes.get(idx, 0.0)
        return -v if invert else v

    def _pedal(self, idx: int, invert: bool) -> float:
        cfg = self.config
        if idx not in self.axes:
            return 0.0
        v = self._axis(idx, invert)
        v = (v + 1.0) / 2.0 if cfg.joy_pedals_rest_at_minus_one else max(v, 0.0)
        return max(dead_zone(v, cfg.joy_dead_zone), 0.0)

    def command(self) -> np.ndarray:
        """Current device command ``[acceleration, steering]`` float32 (2,) in [-1, 1]."""
        cfg = self.config
        steer = dead_zone(self._axis(cfg.joy_steer_axis, cfg.joy_invert_steer), cfg.joy_dead_zone)
        if cfg.joy_brake_axis < 0:
            accel = dead_zone(self._axis(cfg.joy_throttle_axis, cfg.joy_invert_throttle), cfg.joy_dead_zone)
        else:
            accel = self._pedal(cfg.joy_throttle_axis, cfg.joy_invert_throttle) - self._pedal(
                cfg.joy_brake_axis, cfg.joy_invert_brake
            )
        return np.clip(np.array([accel, steer], np.float32), -1.0, 1.0)

    def _decide(self, obs, agent_action, env):
        self.poll()
        action = self.command()
        button = self.config.joy_takeover_button >= 0 and self.config.joy_takeover_button in self.buttons
        deflected = bool(np.any(action != 0.0))
        takeover = (button or deflected) and not self.paused
        return takeover, action, {"button": button, "deflected": deflected, "connected": self.connected}

    def close(self) -> None:
        self.axes.clear()
        self.buttons.clear()
        self.joystick = None


__all__ = ["JoystickGate", "dead_zone", "DISCONNECTED_MESSAGE", "NO_DEVICE_MESSAGE"]
