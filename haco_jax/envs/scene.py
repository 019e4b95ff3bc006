"""Scene construction of the SafeDriving env: obstacles, destination, ego and traffic on a route.

:func:`build_scene` is deterministic in the scene seed (obstacles and ego lane from
``SeedSequence([seed, 1])``, traffic from ``SeedSequence([seed, 2])``), except the traffic with
``EnvConfig.randomize_traffic``, which draws its seed from the env's ``np_random``.
"""

from __future__ import annotations

import math

import numpy as np

from haco_jax.config.env import EnvConfig
from haco_jax.envs.fast_road import FastRoad
from haco_jax.envs.route import Route
from haco_jax.envs.traffic import TrafficVehicle
from haco_jax.envs.vehicles import BrokenDownCar, Cone, DestinationMarker, EgoVehicle

__all__ = ["EGO_START_S", "SLOT", "build_scene", "pick_scene_seed"]

EGO_START_S = 5.0
SLOT = 25.0


def pick_scene_seed(seeds, seed, options, np_random: np.random.Generator) -> int:
    """The scene seed of ``reset(seed=..., options=...)``: ``options["scene_seed"]``, else
    ``seeds[options["scene_index"] % n]``, else ``seeds[seed % n]``, else one drawn from
    ``np_random``."""
    if options and "scene_seed" in options:
        return int(options["scene_seed"])
    if options and "scene_index" in options:
        return seeds[int(options["scene_index"]) % len(seeds)]
    if seed is not None:
        return seeds[int(seed) % len(seeds)]
    return seeds[int(np_random.integers(len(seeds)))]


def build_scene(
    route: Route, cfg: EnvConfig, scene_seed: int, np_random: np.random.Generator
) -> tuple[FastRoad, EgoVehicle]:
    """The road of scene ``scene_seed`` on ``route``, with its objects, ego and traffic
    (``road.ego`` set, the cache refreshed), and the ego."""
    road = FastRoad(route, np_random=np.random.RandomState(scene_seed % (2**32)))
    srng = np.random.default_rng(np.random.SeedSequence([int(scene_seed), 1]))
    if cfg.randomize_traffic:
        trng = np.random.default_rng(int(np_random.integers(2**63 - 1)))
    else:
        trng = np.random.default_rng(np.random.SeedSequence([int(scene_seed), 2]))

    def place(s: float, d: float):
        p = route.point_at(s)
        h = route.heading_at(s)
        return p + d * np.array([-math.sin(h), math.cos(h)]), h

    # obstacles: (s, lane) list, at most one per block, >= 70 m apart
    obstacles: list[tuple[float, int]] = []
    last_s = -1e9
    for k in range(1, route.num_blocks):
        blk_s0 = route.block_s0[k]
        blk = route.blocks[k]
        u_present = srng.random()
        u_lane = int(srng.integers(route.num_lanes))
        u_pos = srng.uniform(0.15, 0.85)
        u_kind = srng.random()
        u_ang = srng.uniform(-0.2, 0.2)
        if u_present >= cfg.obstacle_probability:
            continue
        s = blk_s0 + u_pos * blk.length
        if s - last_s < 70.0 or s > route.length - 25.0 or s < 40.0:
            continue
        last_s = s
        obstacles.append((s, u_lane))
        c = route.lane_center(u_lane)
        if u_kind < 0.5:
            p, h = place(s, c)
            road.objects.append(BrokenDownCar(road, p, h + u_ang))
        else:
            for j, dd in enumerate((-0.35, 0.0, 0.35)):
                p, h = place(s + 2.0 * j, c + dd * route.lane_width)
                road.objects.append(Cone(road, p, h))
    end_p, end_h = place(route.length, 0.0)
    road.objects.append(DestinationMarker(road, end_p, end_h))

    # ego
    if cfg.spawn_lane_index is None:
        lane = int(srng.integers(route.num_lanes))
    else:
        lane = min(cfg.spawn_lane_index, route.num_lanes - 1)
    p, h = place(EGO_START_S, route.lane_center(lane))
    ego = EgoVehicle(road, p, h, cfg.initial_speed, target_speed=cfg.ego_target_speed)
    ego.MAX_SPEED = cfg.max_speed
    ego.reverse_enabled = cfg.vehicle == "v2"
    ego.engage_accel = -0.5 * cfg.max_accel
    road.vehicles.append(ego)
    road.ego = ego

    # traffic
    s = EGO_START_S + 30.0
    while s < route.length - 30.0:
        for lane_id in range(route.num_lanes):
            u_fill = trng.random()
            u_jit = trng.uniform(-4.0, 4.0)
            u_speed = trng.uniform(*cfg.traffic_speed_range)
            if u_fill >= cfg.traffic_density:
                continue
            sv = s + u_jit
            if any(lane_id == ol and os_ - 50.0 < sv < os_ + 15.0 for os_, ol in obstacles):
                continue
            p, h = place(sv, route.lane_center(lane_id))
            v = TrafficVehicle(road, p, h, u_speed, target_speed=u_speed)
            road.vehicles.append(v)
        s += SLOT
    road.refresh_cache()
    return road, ego


def highway_config(c: EnvConfig) -> dict:
    """The highway-env settings of a SafeDriving env with ``c`` (``AbstractEnv.default_config``):
    no highway-env observation (ours is :mod:`haco_jax.envs.observation`), continuous actions,
    the physics and policy rates, the viewer's size and scale."""
    return {
        "observation": {"type": "none"},
        "action": {"type": "ContinuousAction"},
        "simulation_frequency": c.simulation_frequency,
        "policy_frequency": c.policy_frequency,
        "screen_width": c.screen_width,
        "screen_height": c.screen_height,
        "centering_position": [0.5, 0.5],
        "scaling": c.scaling,
        "show_trajectories": False,
        "render_agent": True,
        "offscreen_rendering": None,
        "manual_control": False,
        "real_time_rendering": False,
        "neighbour_vehicles_connected_lanes": False,
    }
