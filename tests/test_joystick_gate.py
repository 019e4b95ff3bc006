"""JoystickGate with synthetic pygame joystick events (no device attached)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
import pygame
import pytest

from haco_jax.human import GateConfig
from haco_jax.human.joystick import DISCONNECTED_MESSAGE, JoystickGate, dead_zone

A_N = np.array([0.2, 0.0], np.float32)


@pytest.fixture(autouse=True)
def video():
    pygame.display.init()
    pygame.display.set_mode((64, 64))
    pygame.event.clear()
    yield
    pygame.display.quit()


def post(t, **kw):
    pygame.event.post(pygame.event.Event(t, **kw))


def axis(a, v):
    post(pygame.JOYAXISMOTION, joy=0, instance_id=0, axis=a, value=v)


def connected_gate(**kw):
    gate = JoystickGate(GateConfig(kind="joystick", **kw))
    if pygame.joystick.get_count() == 0:
        assert gate.paused and gate.status_message  # no device at start: paused, no crash
        post(pygame.JOYDEVICEADDED, device_index=0)
        gate.poll()
    assert gate.connected and not gate.paused
    gate.reset(None)
    return gate


def test_dead_zone():
    assert dead_zone(0.05, 0.1) == 0.0
    assert dead_zone(-1.0, 0.1) == -1.0
    assert dead_zone(0.55, 0.1) == pytest.approx(0.5)


def test_axis_deflection_takes_over():
    gate = connected_gate(joy_dead_zone=0.1)
    axis(0, 0.05)  # inside the dead-zone
    assert not gate.step(None, A_N).takeover
    axis(0, 0.55)
    d = gate.step(None, A_N)
    assert d.takeover and d.takeover_start and d.cost > 0
    assert d.human_action[1] == pytest.approx(0.5)
    axis(1, -1.0)  # stick up = throttle (inverted by default)
    d = gate.step(None, A_N)
    assert d.takeover and not d.takeover_start
    assert d.human_action[0] == pytest.approx(1.0)
    axis(0, 0.0)
    axis(1, 0.0)
    assert not gate.step(None, A_N).takeover


def test_button_takes_over_while_held():
    gate = connected_gate(joy_takeover_button=3)
    post(pygame.JOYBUTTONDOWN, joy=0, instance_id=0, button=3)
    d = gate.step(None, A_N)
    assert d.takeover
    np.testing.assert_allclose(d.human_action, [0.0, 0.0])
    post(pygame.JOYBUTTONUP, joy=0, instance_id=0, button=3)
    assert not gate.step(None, A_N).takeover


def test_pedals_and_inversion():
    gate = connected_gate(
        joy_throttle_axis=2,
        joy_brake_axis=3,
        joy_invert_throttle=False,
        joy_pedals_rest_at_minus_one=True,
        joy_invert_steer=True,
        joy_dead_zone=0.0,
    )
    axis(2, -1.0)
    axis(3, -1.0)  # both pedals at rest
    assert not gate.step(None, A_N).takeover
    axis(2, 1.0)  # throttle fully pressed
    axis(0, 0.5)
    d = gate.step(None, A_N)
    assert d.takeover
    np.testing.assert_allclose(d.human_action, [1.0, -0.5], atol=1e-6)
    axis(3, 0.0)  # brake half pressed
    assert gate.step(None, A_N).human_action[0] == pytest.approx(0.5)


def test_disconnect_pauses_and_reconnect_resumes():
    gate = connected_gate()
    axis(0, 0.9)
    assert gate.step(None, A_N).takeover
    post(pygame.JOYDEVICEREMOVED, instance_id=0)
    d = gate.step(None, A_N)  # must not crash
    assert gate.paused and not gate.connected
    assert gate.status_message == DISCONNECTED_MESSAGE
    assert not d.takeover
    axis(0, 0.9)  # events from a removed device are ignored
    gate.poll()
    assert gate.axes == {}
    post(pygame.JOYDEVICEADDED, device_index=0)
    gate.poll()
    assert gate.connected and not gate.paused and gate.status_message == ""
    axis(0, -0.9)
    assert gate.step(None, A_N).takeover


def test_pause_button_and_quit():
    gate = connected_gate(joy_pause_button=7)
    post(pygame.JOYBUTTONDOWN, joy=0, instance_id=0, button=7)
    gate.poll()
    assert gate.paused
    post(pygame.JOYDEVICEREMOVED, instance_id=0)
    post(pygame.JOYDEVICEADDED, device_index=0)
    gate.poll()
    assert gate.paused  # a user pause survives reconnecting
    post(pygame.KEYDOWN, key=pygame.K_e)
    gate.poll()
    assert not gate.paused
    post(pygame.KEYDOWN, key=pygame.K_ESCAPE)
    gate.poll()
    assert gate.quit_requested
