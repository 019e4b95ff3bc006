"""SafeDriving: HACO's safe-driving benchmark on highway-env's engine (docs/design.md §5).

Scenes
    A scene seed deterministically draws a route (``route.py``): an initial straight then 3-5
    blocks (straights, left/right curves of radius 40-120 m and angle 30-90 deg, S-bends), 2-4
    lanes (mostly 3) of width 3.5-4 m, a few hundred metres long, the destination at the end;
    static obstacles (broken-down car or a row of cones, on one lane) with probability
    ``obstacle_probability`` per block; IDM/MOBIL traffic with ``traffic_density``. The ego spawns
    5 m after the start. ``split="train"`` / ``"test"`` select 50 disjoint seeds each
    (``EnvConfig.seeds``). ``reset(seed=k)`` picks scene ``seeds[k % n]``; ``reset(options=
    {"scene_seed": s})`` selects scene seed ``s`` directly; a plain ``reset()`` draws from the
    env's RNG.

Action ``Box(-1, 1, (2,))`` = ``[acceleration, steering]``, clipped to [-1, 1]:
    acceleration [m/s^2] = action[0] * max_accel (5);  steering [rad] = action[1] * max_steer
    (0.35), front-wheel angle of highway-env's kinematic bicycle model, > 0 turns right (towards
    higher lane indices / the right road edge). Speed is clipped to [0, max_speed]; with
    ``vehicle="v2"`` (default) 1 s of braking (action[0] <= -0.5) at standstill engages a
    reverse gear (up to 3 m/s backwards; ``vehicles.EgoVehicle``), ``"v1"`` has none.
    Rates: policy 10 Hz (0.1 s a step); physics ``simulation_frequency`` (10 Hz default).

Observation float32, every entry in fixed bounds (see ``observation.py`` for the tables): ego
    state [0:8] (speed, heading error, lane offset, left / right road-edge distances, last action,
    centre-line offset), navigation [8:20] (4 centre-line checkpoints 10/20/40/80 m ahead in the
    ego frame, curvature at 0/25/50 m, remaining fraction), lidar [20:260] (240 beams, 50 m, over
    vehicles and obstacles); with ``observation="v2"`` (default) then the perception block
    [260:292] (nearest object ahead / behind in the ego's and each neighbour lane within 80 m: gap,
    relative speed, static flag; lane index, lane count; the reverse gear). ``observation="v1"``: the first 260.

Reward (baselines / test return only)
    ``progress along the route [m] + 0.1 * speed / max_speed`` per step, ``+10`` on arrival,
    ``-5`` (``crash_penalty``) on a step that costs (a new contact event or road departure).

Collisions (``crash_terminates``)
    Default ``False``, the protocol of the paper's MetaDrive env: a collision with a vehicle or
    an object costs and the episode goes on; only road departure ends it.

    * Contacts: in each physics step the road records the objects (by id) the ego touches:
      those whose bodies overlap the ego's, and those whose push-back (highway-env's ``impact``,
      set when the bodies were about to overlap) the ego takes in that step. A policy step's
      contact set is the union over its physics sub-steps.
    * A *new contact event* is an object in contact on this policy step that was not in
      contact on the previous one: an object stops counting while the two stay in contact, and
      counts again after they separate and touch again.
    * A collision costs 1 once per contact event: ``info["cost"]`` is 1.0 on a step with at
      least one new contact event or a road departure, else 0.0 (two new contacts within the
      same 0.1 s step cost 1 together; ``info["collisions"]`` counts both).
    * A new contact sets the ego speed to 0; highway-env's push separates the bodies, and while
      they stay in contact the ego keeps its speed (zeroing it on every overlapping step pins
      the car to what it hit). A traffic car that is hit brakes to a stop and stays stopped
      (highway-env marks it crashed). Arrival after a collision is an arrival.

    ``True`` is the strict protocol: any collision (``info["crashed"]``) ends the episode,
    costs 1, and an arrival step with a collision is not an arrival.

Termination / info
    ``terminated`` on arrival (``info["arrived"]``: within ``arrival_distance`` of the route's
    end and on the road), road departure (``info["out_of_road"]``: the ego centre is more than
    half the road width (+``out_of_road_margin``) from the centre line, or behind the start) and,
    with ``crash_terminates=True``, collision. ``truncated`` at ``horizon`` (1000) steps.
    ``info["cost"]`` = 1.0 on a step with a new contact event (strict: a collision) or a road
    departure, else 0.0; ``info["crashed"]`` = a new contact event this step (strict: the ego
    collided); ``info["in_contact"]`` = the ego touches something this step;
    ``info["episode_cost"]`` / ``info["collisions"]`` = the episode's running totals of cost and
    of contact events; also ``route_completion`` in [0, 1], ``speed`` [m/s], ``scene_seed``,
    ``progress``, ``steps``.

For other components
    ``env.unwrapped.vehicle`` (ego, ``EgoVehicle``: position, heading, speed, route_s, route_d,
    lane_index), ``env.unwrapped.route`` (``Route``: blocks, lanes, frenet(), polyline, lane
    centres), ``env.unwrapped.road`` (highway-env road: ``vehicles``, ``objects``),
    ``env.unwrapped.road_state()`` (lane offset, edge distances, heading error...),
    ``env.unwrapped.action_to_controls(a)`` (the exact action mapping), ``env.unwrapped.dt``.

Code: the env class here drives the steps; scene construction is in ``scene.py``, the contact
events, reward, cost, termination and info in ``outcome.py``, the observation (and
``road_state``) in ``observation.py``, rendering in ``viewer.py``; the road, the ego and the
traffic in ``fast_road.py``, ``vehicles.py`` and ``traffic.py``.
"""

from __future__ import annotations

import os
from typing import Optional

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from haco_jax.config.env import EnvConfig
from haco_jax.envs.observation import (
    N_EGO_NAV,
    Lidar,
    ego_nav_features,
    observation_dim,
    observation_space,
    perception_features,
    road_state,
)
from haco_jax.envs.outcome import contact_events, judge_step, step_info
from haco_jax.envs.route import Route, generate_route
from haco_jax.envs.scene import build_scene, highway_config, pick_scene_seed
from haco_jax.envs.vehicles import EgoVehicle
from haco_jax.envs.viewer import SafeDrivingViewer

__all__ = ["SafeDrivingEnv"]


class SafeDrivingEnv(AbstractEnv):
    """HACO's SafeDriving benchmark (see the module docstring)."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, config: EnvConfig | dict | None = None, render_mode: Optional[str] = None, **overrides):
        if config is None:
            config = EnvConfig()
        elif isinstance(config, dict):
            config = EnvConfig(**config)
        if overrides:
            config = config.replace(**overrides)
        self.env_config: EnvConfig = config
        self.route: Route | None = None
        self.scene_seed: int = -1
        self._route_cache: dict[int, Route] = {}
        self._lidar = Lidar(config.lidar_beams, config.lidar_range)
        self._t = 0
        self._prev_contacts: set[int] = set()  # ids of the objects in contact on the last step
        self._episode_cost = 0.0
        self._collisions = 0
        self._last_obs = None
        if (
            render_mode == "rgb_array"
            and "SDL_VIDEODRIVER" not in os.environ
            and not os.environ.get("DISPLAY")
            and not os.environ.get("WAYLAND_DISPLAY")
        ):
            os.environ["SDL_VIDEODRIVER"] = "offscreen"
        super().__init__(config=None, render_mode=render_mode)

    # ----------------------------------------------------------------- highway-env plumbing
    def default_config(self) -> dict:  # type: ignore[override]
        return highway_config(self.env_config)

    def define_spaces(self) -> None:
        self.observation_type = None
        self.action_type = None
        self.observation_space = observation_space(self.env_config.lidar_beams, self.env_config.observation)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def update_metadata(self, video_real_time_ratio=1):
        self.metadata["render_fps"] = self.env_config.policy_frequency

    @property
    def dt(self) -> float:
        """Seconds per policy step."""
        return 1.0 / self.env_config.policy_frequency

    @property
    def frames_per_step(self) -> int:
        return self.env_config.simulation_frequency // self.env_config.policy_frequency

    @property
    def seeds(self) -> tuple[int, ...]:
        return self.env_config.seeds

    def action_to_controls(self, action) -> tuple[float, float]:
        """``action`` (2,) in [-1, 1] -> ``(acceleration m/s^2, steering rad)`` (clipped)."""
        a0 = min(max(float(action[0]), -1.0), 1.0)
        a1 = min(max(float(action[1]), -1.0), 1.0)
        return a0 * self.env_config.max_accel, a1 * self.env_config.max_steer

    # ----------------------------------------------------------------- scene construction
    def _get_route(self, scene_seed: int) -> Route:
        r = self._route_cache.get(scene_seed)
        if r is None:
            r, _ = generate_route(scene_seed, self.env_config)
            if len(self._route_cache) > 256:
                self._route_cache.clear()
            self._route_cache[scene_seed] = r
        return r

    def _build_scene(self, scene_seed: int) -> None:
        self.route = self._get_route(scene_seed)
        self.road, self.vehicle = build_scene(self.route, self.env_config, scene_seed, self.np_random)

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super(AbstractEnv, self).reset(seed=seed)  # gym.Env.reset: seeds self.np_random
        scene = pick_scene_seed(self.env_config.seeds, seed, options, self.np_random)
        self.scene_seed = scene
        self.time = 0.0
        self.steps = 0
        self._t = 0
        self._prev_contacts = set()
        self._episode_cost = 0.0
        self._collisions = 0
        self.done = False
        self._build_scene(scene)
        obs = self._observe()
        info = self._make_info(False, False, False, 0.0)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _reset(self) -> None:  # pragma: no cover - required by AbstractEnv, unused
        self._build_scene(self.env_config.seeds[0])

    def step(self, action):
        if self.road is None or self.vehicle is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        cfg = self.env_config
        ego: EgoVehicle = self.vehicle
        acc, steer = self.action_to_controls(a)
        ego.action = {"acceleration": acc, "steering": steer}
        ego.last_action = np.clip(a, -1.0, 1.0).astype(np.float32)
        if not cfg.crash_terminates:
            ego.crashed = False
        s0 = ego.route_s
        dt = 1.0 / cfg.simulation_frequency
        road = self.road
        contacts: set[int] = set()
        for _ in range(self.frames_per_step):
            road.act()
            road.step(dt)
            contacts |= road.ego_contacts
            self.steps += 1
            self.time += dt
        self._t += 1

        progress = ego.route_s - s0
        crashed, in_contact, new_contacts = contact_events(
            cfg.crash_terminates, ego.crashed, contacts, self._prev_contacts
        )
        if crashed and not cfg.crash_terminates:
            # A new contact stops the car. Only a new one: zeroing the speed on every
            # overlapping step pins the ego to what it hit (with the speed zeroed, the
            # push-back keeps it touching and it cannot turn away; measured: a car steering
            # round a broken-down car ahead did not get past in 600 steps).
            ego.speed = 0.0
        self._prev_contacts = contacts
        out_of_road, arrived, reward, cost, terminated, truncated = judge_step(
            cfg, self.route, ego, progress, crashed, self._t
        )
        self._episode_cost += cost
        self._collisions += new_contacts
        obs = self._observe()
        info = self._make_info(crashed, out_of_road, arrived, cost, in_contact)
        info["progress"] = float(progress)
        self.done = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), terminated, truncated, info

    def _make_info(self, crashed, out_of_road, arrived, cost, in_contact=False) -> dict:
        return step_info(self.vehicle, self.route, self.env_config.arrival_distance, crashed=crashed,
                         out_of_road=out_of_road, arrived=arrived, cost=cost, in_contact=in_contact,
                         episode_cost=self._episode_cost, collisions=self._collisions, scene_seed=self.scene_seed,
                         steps=self._t)  # fmt: skip

    def _observe(self) -> np.ndarray:
        ego = self.vehicle
        road = self.road
        cfg = self.env_config
        out = np.empty(observation_dim(cfg.lidar_beams, cfg.observation), dtype=np.float32)
        ego_nav_features(out, ego, self.route, cfg.max_speed, ego.last_action)
        keep = road._not_ego
        lidar_end = N_EGO_NAV + cfg.lidar_beams
        self._lidar.scan(ego, road._pos[keep], road._hd[keep], road._hl[keep], road._hw[keep], out[N_EGO_NAV:lidar_end])
        if cfg.observation == "v2":
            perception_features(out[lidar_end:], ego, road, self.route, cfg.max_speed, cfg.perception_range)
        self._last_obs = out
        return out

    # ----------------------------------------------------------------- helpers for others
    def road_state(self) -> dict:
        """Ground-truth ego road geometry (metres / radians): :func:`observation.road_state`."""
        return road_state(self.vehicle, self.route)

    def render(self):
        if self.render_mode is None:
            return None
        if self.viewer is None:
            self.viewer = SafeDrivingViewer(self)
        self.viewer.display()
        if not self.viewer.offscreen:
            self.viewer.handle_events()
        if self.render_mode == "rgb_array":
            return self.viewer.get_image()
        return None
