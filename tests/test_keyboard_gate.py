"""KeyboardGate with synthetic pygame events (offscreen video), and the HUD window."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
import pygame
import pytest

from haco_jax.human import GateConfig
from haco_jax.human.display import DrivingWindow, HudState
from haco_jax.human.keyboard import KeyboardGate

A_N = np.array([0.2, 0.5], np.float32)  # not parallel to the human commands


@pytest.fixture
def window():
    win = DrivingWindow(frame_size=(320, 120), hud_height=110)
    pygame.event.clear()
    yield win
    win.close()


def key(down, k):
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN if down else pygame.KEYUP, key=k))


def test_takeover_while_held_and_release_after_keyup(window):
    cfg = GateConfig(kind="keyboard", kb_steer_increment=0.2, kb_steer_decay=0.3, kb_throttle=0.8)
    gate = KeyboardGate(cfg)
    gate.reset(None)
    assert not gate.step(None, A_N).takeover
    key(True, pygame.K_w)
    d = gate.step(None, A_N)
    assert d.takeover and d.takeover_start and d.cost > 0
    np.testing.assert_allclose(d.human_action, [0.8, 0.0])
    key(True, pygame.K_d)  # steer right: increments per step
    steers = [gate.step(None, A_N).human_action[1] for _ in range(3)]
    np.testing.assert_allclose(steers, [0.2, 0.4, 0.6], atol=1e-6)
    key(False, pygame.K_d)
    d = gate.step(None, A_N)
    assert d.takeover and d.cost == 0.0  # still held W, continuing takeover
    assert d.human_action[1] == pytest.approx(0.3)  # decays toward 0
    key(False, pygame.K_w)
    d = gate.step(None, A_N)
    assert not d.takeover
    assert d.human_action[1] == pytest.approx(0.0)
    # left arrow steers negative; S brakes
    key(True, pygame.K_LEFT)
    key(True, pygame.K_s)
    d = gate.step(None, A_N)
    assert d.takeover and d.takeover_start
    assert d.human_action[1] < 0 and d.human_action[0] == pytest.approx(cfg.kb_brake)


def test_invert_steer(window):
    gate = KeyboardGate(GateConfig(kind="keyboard", kb_invert_steer=True))
    gate.reset(None)
    key(True, pygame.K_a)
    assert gate.step(None, A_N).human_action[1] > 0


def test_sticky_toggle(window):
    gate = KeyboardGate()
    gate.reset(None)
    key(True, pygame.K_SPACE)
    key(False, pygame.K_SPACE)
    ds = [gate.step(None, A_N) for _ in range(3)]
    assert all(d.takeover for d in ds)
    assert [d.takeover_start for d in ds] == [True, False, False]
    np.testing.assert_allclose(ds[0].human_action, [0.0, 0.0])  # coasting, no keys
    key(True, pygame.K_SPACE)
    assert not gate.step(None, A_N).takeover


def test_pause_and_quit(window):
    gate = KeyboardGate()
    gate.reset(None)
    assert not gate.paused
    key(True, pygame.K_e)
    gate.poll()
    assert gate.paused and gate.status_message
    key(True, pygame.K_w)
    assert not gate.step(None, A_N).takeover  # no takeover while paused
    key(True, pygame.K_e)
    gate.poll()
    assert not gate.paused
    assert gate.step(None, A_N).takeover  # W still held
    assert not gate.quit_requested
    key(True, pygame.K_ESCAPE)
    gate.poll()
    assert gate.quit_requested
    gate.close()


def test_window_close_event_requests_quit(window):
    gate = KeyboardGate()
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    gate.poll()
    assert gate.quit_requested


def test_hud_renders_frame_and_text(window):
    h, w = 60, 160  # smaller than the window frame area: it is scaled up
    frame = np.zeros((h, w, 3), np.uint8)
    frame[..., 2] = 200  # blue road frame
    gate = KeyboardGate()
    gate.reset(None)
    key(True, pygame.K_w)
    gate.step(None, A_N)
    hud = HudState.from_gate(gate, safety_violations=2, successes=1)
    assert hud.takeover and hud.takeover_rate == 1.0 and hud.total_cost > 0
    window.render(frame, hud)
    px = window.pixels()
    assert px.shape == (120 + 110, 320, 3)
    # scaled frame: centre pixel is the frame's blue
    np.testing.assert_array_equal(px[60, 160], [0, 0, 200])
    # takeover border is red
    assert px[1, 160, 0] > 150 and px[1, 160, 1] < 100
    # HUD panel has text: several distinct colours / bright pixels
    panel = px[120:]
    assert (panel.max(axis=2) > 200).sum() > 200
    # paused banner + status message also render; agent border is green
    window.render(None, HudState(paused=True, status_message="joystick disconnected"))
    px2 = window.pixels()
    assert px2[1, 160, 1] > 150 and px2[1, 160, 0] < 100
    assert not np.array_equal(px, px2)
    assert not window.process_events()
