"""The paper's collision protocol (default ``crash_terminates=False``): a collision costs 1 once per
contact event and the episode goes on; the strict protocol (``crash_terminates=True``) ends it.
Safe-success reporting in ``evaluate``."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import numpy as np
import pytest

from haco_jax.envs import EnvConfig, make_env
from haco_jax.envs.traffic import TrafficVehicle
from haco_jax.envs.vehicles import BrokenDownCar, Cone
from haco_jax.evaluation.rollout import run_episode, summarize

EMPTY = dict(traffic_density=0.0, obstacle_probability=0.0)
FULL = np.array([1.0, 0.0])


def _place(env, s, d_from_lane0):
    r = env.unwrapped.route
    h = r.heading_at(s)
    d = r.lane_center(0) + d_from_lane0
    return r.point_at(s) + d * np.array([-np.sin(h), np.cos(h)]), h


def _add(env, obj):
    u = env.unwrapped
    (u.road.vehicles if isinstance(obj, TrafficVehicle) else u.road.objects).append(obj)
    u.road.refresh_cache()
    return obj


def _scene(**kw):
    """An empty road, the ego in lane 0 and nothing else (on a straight start: s < 50 m)."""
    env = make_env(**EMPTY, spawn_lane_index=0, **kw)
    env.reset(seed=0)
    return env


def _drive(env, actions):
    out = []
    for a in actions:
        _, r, te, tr, info = env.step(a)
        out.append((r, te, tr, info))
        if te or tr:
            break
    return out


def test_default_is_the_papers_protocol():
    assert EnvConfig().crash_terminates is False


def test_stopped_car_ahead_costs_once_per_contact_event():
    env = _scene()
    car = _add(env, BrokenDownCar(env.unwrapped.road, *_place(env, 25.0, 0.0)))
    steps = _drive(env, [FULL] * 120)
    infos = [i for _, _, _, i in steps]
    assert len(steps) == 120 and not any(te for _, te, _, _ in steps)  # a collision never ends it
    contact = [i["in_contact"] for i in infos]
    cost = [i["cost"] for i in infos]
    # One object: a step costs exactly when a contact with it starts.
    for t, info in enumerate(infos):
        starts = contact[t] and not (t > 0 and contact[t - 1])
        assert cost[t] == float(starts) and info["crashed"] == starts, t
    first = contact.index(True)
    assert cost[first] == 1.0 and infos[first]["speed"] == 0.0  # the ego stops on contact
    assert steps[first][0] < 0  # crash penalty
    assert contact[first + 1] and cost[first + 1] == 0.0  # still in contact: no new cost
    # separation (the push) then a new contact: a second event
    later = [t for t in range(first + 1, len(infos)) if cost[t] == 1.0]
    assert later and not all(contact[first : later[0]])
    events = sum(cost)
    assert events >= 3 and infos[-1]["collisions"] == events and infos[-1]["episode_cost"] == events
    # the contact flag is geometric: the ego touches the car's rear (centres 4.8 m apart)
    ego = env.unwrapped.vehicle
    assert car.route_s - ego.route_s > 4.0 and not infos[-1]["out_of_road"]


def test_contact_memory_is_cleared_at_reset():
    env = _scene()
    _add(env, BrokenDownCar(env.unwrapped.road, *_place(env, 25.0, 0.0)))
    while not env.step(FULL)[4]["in_contact"]:
        pass
    assert env.unwrapped._prev_contacts  # the episode is left while touching the car
    _, info = env.reset(seed=0)
    assert env.unwrapped._prev_contacts == set() and info["collisions"] == 0 and info["episode_cost"] == 0.0


def test_no_cost_for_a_clear_road_and_cost_sums_agree():
    env = _scene()
    infos = [i for *_, i in _drive(env, [np.array([0.5, 0.0])] * 30)]
    assert not any(i["in_contact"] or i["crashed"] for i in infos)
    assert infos[-1]["episode_cost"] == 0.0 and infos[-1]["collisions"] == 0


def test_two_new_contacts_in_one_step_cost_once():
    env = _scene()
    road = env.unwrapped.road
    for dd in (-0.5, 0.5):
        _add(env, Cone(road, *_place(env, 25.0, dd)))
    for r, te, tr, info in _drive(env, [FULL] * 40):
        if info["crashed"]:
            break
    assert info["collisions"] == 2 and info["cost"] == 1.0 and info["episode_cost"] == 1.0
    assert not te


def test_hit_traffic_car_stops_and_the_episode_goes_on():
    env = _scene()
    car = _add(env, TrafficVehicle(env.unwrapped.road, *_place(env, 30.0, 0.0), 2.0, target_speed=2.0))
    steps = _drive(env, [FULL] * 40 + [np.array([-1.0, 0.0])] * 40)
    infos = [i for *_, i in steps]
    assert len(steps) == 80 and not any(te for _, te, _, _ in steps)
    assert infos[-1]["collisions"] >= 1 and car.crashed
    assert car.speed < 0.05  # highway-env brakes a crashed car to a stop


def test_road_departure_still_terminates():
    env = _scene()
    steps = _drive(env, [np.array([0.3, -0.6])] * 200)
    r, te, tr, info = steps[-1]
    assert te and info["out_of_road"] and info["cost"] == 1.0 and not info["arrived"] and r < 0
    assert info["episode_cost"] == 1.0 and info["collisions"] == 0


def test_strict_protocol_ends_the_episode_on_the_first_collision():
    env = _scene(crash_terminates=True)
    _add(env, BrokenDownCar(env.unwrapped.road, *_place(env, 25.0, 0.0)))
    steps = _drive(env, [FULL] * 100)
    r, te, tr, info = steps[-1]
    assert te and info["crashed"] and info["cost"] == 1.0 and not info["arrived"] and r < 0
    assert sum(i["cost"] for *_, i in steps) == 1.0 and info["collisions"] == 1
    assert not any(i["crashed"] for *_, i in steps[:-1])


def _lane_keeper(env):
    def policy(obs):
        u = env.unwrapped
        st = u.road_state()
        steer = np.clip(-0.5 * st["lane_offset"] - 1.5 * st["heading_error"], -1, 1)
        return np.array([np.clip(0.5 * (10.0 - u.vehicle.speed), -1, 1), steer])

    return policy


def _clip_a_cone(env):
    """A cone whose edge overlaps the ego's path by 0.2 m: the ego scrapes past it."""
    _add(env, Cone(env.unwrapped.road, *_place(env, 40.0, 1.1)))


@pytest.mark.parametrize("strict", [False, True])
def test_arrival_after_a_collision_is_a_success_but_not_a_safe_success(strict):
    env = make_env(**EMPTY, num_blocks_range=(1, 1), spawn_lane_index=0, crash_terminates=strict)
    rec = run_episode(_lane_keeper(env), env, 1, on_reset=_clip_a_cone)
    assert rec["collisions"] == 1 and rec["cost"] == 1.0 and rec["crashed"]
    if strict:
        assert not rec["success"] and not rec["safe_success"] and rec["route_completion"] < 0.5
    else:
        assert rec["success"] and not rec["safe_success"] and rec["route_completion"] == 1.0
    clean = run_episode(_lane_keeper(env), env, 1)  # the same drive without the cone
    assert clean["success"] and clean["safe_success"] and clean["cost"] == 0.0 and clean["collisions"] == 0
    summary = summarize([rec, clean])
    assert summary["success_rate"] == (0.5 if strict else 1.0) and summary["safe_success_rate"] == 0.5
    assert summary["collisions_per_episode"] == 0.5 and summary["mean_cost"] == 0.5
    assert summary["crash_rate"] == 0.5


def test_summarize_safe_success_needs_zero_cost():
    recs = [
        dict(success=True, safe_success=True, cost=0.0, collisions=0, crashed=False),
        dict(success=True, safe_success=False, cost=2.0, collisions=2, crashed=True),
        dict(success=False, safe_success=False, cost=1.0, collisions=0, crashed=False),
    ]
    for r in recs:
        r.update({"return": 0.0, "route_completion": 1.0, "out_of_road": False, "mean_speed": 1.0, "length": 5})
    s = summarize(recs)
    assert s["success_rate"] == pytest.approx(2 / 3) and s["safe_success_rate"] == pytest.approx(1 / 3)
    assert s["mean_cost"] == pytest.approx(1.0) and s["collisions_per_episode"] == pytest.approx(2 / 3)


def test_ego_that_hit_a_car_can_steer_past_it():
    """The ego stops on a new contact only: stopping it on every overlapping step pinned it to the
    car it hit (the push-back kept it touching; it never got past in 600 steps)."""
    env = make_env(**EMPTY, spawn_lane_index=1)
    env.reset(seed=0)
    r = env.unwrapped.route
    off = r.lane_center(1) - r.lane_center(0)
    car = _add(env, BrokenDownCar(env.unwrapped.road, *_place(env, 25.0, off)))
    ego = env.unwrapped.vehicle
    hit = None
    for t in range(300):
        if hit is None:
            a = FULL
        else:  # change to lane 0 and go round
            st = env.unwrapped.road_state()
            a = np.array([0.6, np.clip(1.0 * (r.lane_center(0) - st["d"]) - 2.0 * st["heading_error"], -1, 1)])
        _, _, te, tr, info = env.step(a)
        hit = t if hit is None and info["crashed"] else hit
        if ego.route_s > car.route_s + 5.0 or te:
            break
    assert hit is not None and not te
    assert ego.route_s > car.route_s + 5.0 and t - hit < 200, (hit, t)


@pytest.mark.parametrize("strict", [False, True])
def test_arrival_on_a_contact_step(strict):
    """A cone just past the arrival line: the contact starts on the step the ego arrives."""
    env = make_env(
        **EMPTY,
        num_blocks_range=(1, 1),
        curve_radius_range=(1000.0, 1000.0),
        curve_angle_range=(5.0, 5.0),
        spawn_lane_index=0,
        crash_terminates=strict,
    )
    env.reset(seed=1)
    length = env.unwrapped.route.length
    _add(env, Cone(env.unwrapped.road, *_place(env, length - 5.0 + 3.5, 1.0)))
    policy = _lane_keeper(env)
    contact_before = False
    for _ in range(500):
        _, r, te, tr, info = env.step(policy(None))
        if te or tr:
            break
        contact_before |= info["in_contact"]
    assert te and info["crashed"] and info["cost"] == 1.0 and info["collisions"] == 1 and not contact_before
    assert info["arrived"] is (not strict)  # strict: a collision is never an arrival
    cfg = env.unwrapped.env_config
    bonus = cfg.arrival_reward if not strict else 0.0
    assert bonus - cfg.crash_penalty < r < bonus - cfg.crash_penalty + 2.0
