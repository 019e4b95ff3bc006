"""forecast_unsafe: detects collisions and road departures, does not mutate the env.

Its cost is measured in ``bench/env_speed.py`` (a timed unit test fails on a loaded machine)."""

import copy
import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import numpy as np

from haco_jax.envs import make_env
from haco_jax.envs.forecast import forecast_unsafe
from haco_jax.envs.vehicles import BrokenDownCar
from haco_jax.human.expert import ExpertDriver

EMPTY = dict(traffic_density=0.0, obstacle_probability=0.0)


def _env_with_obstacle(s_obst=30.0):
    env = make_env(**EMPTY, spawn_lane_index=0)
    env.reset(seed=0)
    u = env.unwrapped
    r = u.route
    p, h = r.point_at(s_obst), r.heading_at(s_obst)
    p = p + r.lane_center(0) * np.array([-np.sin(h), np.cos(h)])
    u.road.objects.append(BrokenDownCar(u.road, p, h))
    u.road.refresh_cache()
    return env


def _snapshot(env):
    u = env.unwrapped
    return [(v.position.copy(), v.heading, v.speed) for v in u.road.vehicles], u.steps, u.time


def test_safe_on_empty_road():
    env = make_env(**EMPTY, spawn_lane_index=1)
    env.reset(seed=0)
    assert forecast_unsafe(env, np.array([0.0, 0.0]), 10) == (False, "")


def test_detects_road_departure():
    env = make_env(**EMPTY, spawn_lane_index=0)
    env.reset(seed=0)
    unsafe, reason = forecast_unsafe(env, np.array([0.5, -1.0]), 10)
    assert unsafe and reason == "out_of_road"
    assert forecast_unsafe(env, np.array([0.5, -1.0]), 1) == (False, "")


def test_detects_collision_and_no_mutation():
    env = _env_with_obstacle(25.0)
    before = _snapshot(env)
    unsafe, reason = forecast_unsafe(env, np.array([1.0, 0.0]), 15)
    assert unsafe and reason == "collision"
    after = _snapshot(env)
    for (p0, h0, v0), (p1, h1, v1) in zip(before[0], after[0]):
        np.testing.assert_array_equal(p0, p1)
        assert h0 == h1 and v0 == v1
    assert before[1:] == after[1:]
    # braking hard avoids it
    assert forecast_unsafe(env, np.array([-1.0, 0.0]), 15) == (False, "")


def test_agrees_with_real_rollouts():
    """Holding the action in a copy of the env: forecast matches the real outcome."""
    rng = np.random.default_rng(0)
    env = make_env(split="test", traffic_density=0.3, obstacle_probability=0.6)
    ex = ExpertDriver()
    agree = total = 0
    missed = 0
    for ep in range(3):
        env.reset(seed=ep)
        ex.reset(env)
        for t in range(60):
            if t % 6 == 0:
                a = rng.uniform(-1, 1, 2)
                pred, _ = forecast_unsafe(env, a, 10)
                sim = copy.deepcopy(env)
                real = False
                for _ in range(10):
                    _, _, te, tr, info = sim.step(a)
                    if info["cost"] > 0:
                        real = True
                        break
                    if te or tr:
                        break
                agree += int(pred == real)
                missed += int(real and not pred)
                total += 1
            _, _, te, tr, _ = env.step(ex.act(env))
            if te or tr:
                break
    assert total >= 20
    assert agree / total >= 0.9, (agree, total)
    assert missed <= 1
