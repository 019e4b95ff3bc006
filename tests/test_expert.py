"""ExpertDriver: API, determinism, drives a few test scenes safely (full 50: experiments/)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym
import numpy as np

import haco_jax.envs  # noqa: F401
from haco_jax.envs import EnvConfig, make_env
from haco_jax.human.expert import ExpertDriver


def _drive(env, scene_seed, expert=None):
    expert = expert or ExpertDriver()
    env.reset(options={"scene_seed": scene_seed})
    expert.reset(env)
    acts, cost, done = [], 0.0, False
    while not done:
        a = expert.act(env)
        acts.append(a)
        _, _, te, tr, info = env.step(a)
        cost += info["cost"]
        done = te or tr
    return np.array(acts), cost, info


def test_action_format():
    env = make_env()
    env.reset(seed=0)
    ex = ExpertDriver()
    ex.reset(env)
    a = ex.act(env)
    assert a.dtype == np.float32 and a.shape == (2,)
    assert np.all(a >= -1) and np.all(a <= 1)
    assert env.action_space.contains(a)


def test_expert_drives_test_scenes_safely():
    env = make_env(split="test")
    for seed in EnvConfig(split="test").seeds[:3]:
        _, cost, info = _drive(env, seed)
        assert info["arrived"], (seed, info)
        assert cost == 0.0


def test_expert_passes_obstacles():
    # a scene with obstacles and traffic everywhere: the expert changes lanes around them
    env = make_env(split="test", obstacle_probability=1.0, traffic_density=0.3)
    seed = EnvConfig(split="test").seeds[0]
    env.reset(options={"scene_seed": seed})
    n_obst = sum(type(o).__name__ in ("BrokenDownCar", "Cone") for o in env.unwrapped.road.objects)
    assert n_obst >= 1
    _, cost, info = _drive(env, seed)
    assert info["arrived"] and cost == 0.0


def test_expert_deterministic_and_works_wrapped():
    seed = EnvConfig(split="test").seeds[1]
    a1, _, _ = _drive(make_env(split="test"), seed)
    a2, _, _ = _drive(gym.make("haco/SafeDriving-v0", split="test"), seed)
    np.testing.assert_array_equal(a1, a2)


def test_expert_perception_range_hides_far_objects_and_still_drives_safely():
    import pytest

    from haco_jax.human import GateConfig, make_gate

    with pytest.raises(ValueError, match="perception_m"):
        ExpertDriver(perception_m=0.0)
    env = make_env(split="test", obstacle_probability=1.0, traffic_density=0.3)
    seed = EnvConfig(split="test").seeds[0]
    env.reset(options={"scene_seed": seed})
    blind, seeing = ExpertDriver(perception_m=1e-3), ExpertDriver()
    for expert in (blind, seeing):
        expert.reset(env)
        expert.act(env)
    lanes = {blind._ctrl.lane_index}
    lanes |= set(env.unwrapped.road.network.side_lanes(blind._ctrl.lane_index))
    ego = env.unwrapped.vehicle
    seen = [(lane, o) for lane in lanes for o in seeing._ctrl.neighbours(lane) if o is not None]
    assert seen, "the unlimited expert sees the objects of its lanes"
    assert all(o is None for lane in lanes for o in blind._ctrl.neighbours(lane))
    lane, far = max(seen, key=lambda lo: abs(lo[1].route_s - ego.route_s))
    gap = abs(far.route_s - ego.route_s) - 0.5 * (ego.LENGTH + far.LENGTH)
    just_beyond, just_within = ExpertDriver(perception_m=gap - 0.5), ExpertDriver(perception_m=gap + 0.5)
    for expert in (just_beyond, just_within):
        expert.reset(env)
        expert.act(env)
    assert far in just_within._ctrl.neighbours(lane)
    assert far not in just_beyond._ctrl.neighbours(lane)
    # at the agent's lidar range the expert still passes every obstacle of this scene safely
    _, cost, info = _drive(env, seed, ExpertDriver(perception_m=50.0))
    assert info["arrived"] and cost == 0.0
    # the simulated human builds its expert with the configured range
    assert make_gate(GateConfig(expert_perception_m=50.0)).expert.perception_m == 50.0
    assert make_gate(GateConfig()).expert.perception_m == float("inf")
