"""`ExpertDriver`: a rule-based SafeDriving driver with ground-truth access.

Each call mirrors the ego's state (position, heading, speed, lane) into a private IDM/MOBIL
controller (a subclass of highway-env's ``IDMVehicle``, never added to the road) and reads its
commands:
- longitudinal: IDM acceleration w.r.t. the leader (vehicle *or* obstacle) in the current lane and,
  during a lane change, the target lane;
- lateral: MOBIL lane choice (also allowed when stopped, so that it can leave a lane blocked by an
  obstacle) and highway-env's cascaded lane-following steering along the route's lanes;
then normalises them into the action space: ``[accel / max_accel, steer / max_steer]`` clipped to
[-1, 1] (the env's mapping, ``env.unwrapped.action_to_controls``).

API::

    expert = ExpertDriver(target_speed=16.0)
    expert.reset(env)            # after env.reset(); cheap
    a = expert.act(env)          # np.float32 (2,) in [-1, 1]; deterministic given the env state

``env`` may be wrapped (``env.unwrapped`` is used).
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from haco_jax.envs.vehicles import DriverMixin

__all__ = ["ExpertDriver"]


class _ExpertController(DriverMixin, IDMVehicle):
    """IDM/MOBIL controller mirrored onto the ego (class-level parameters are ours only)."""

    ACC_MAX = 6.0
    COMFORT_ACC_MAX = 3.0
    COMFORT_ACC_MIN = -5.0
    DISTANCE_WANTED = 4.0 + Vehicle.LENGTH
    TIME_WANTED = 1.2
    DELTA = 4.0
    POLITENESS = 0.0
    LANE_CHANGE_MIN_ACC_GAIN = 0.15
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 1.5
    LANE_CHANGE_DELAY = 0.5

    perception_m = float("inf")  # [m] bumper gap beyond which objects are not seen (per instance)

    def on_state_update(self) -> None:  # never stepped; its state is mirrored from the ego
        pass

    def neighbours(self, lane_index):
        """As the traffic's, but objects whose bumper gap to the ego exceeds ``perception_m`` are
        not seen (None), as the agent's lidar does not see beyond its range."""
        return tuple(
            o if o is not None and self.bumper_gap(o) <= self.perception_m else None
            for o in super().neighbours(lane_index)
        )


class ExpertDriver:
    """Rule-based expert: IDM + MOBIL + lane-following steering, mirrored onto the ego."""

    def __init__(self, target_speed: float = 16.0, perception_m: float | None = None):
        """``perception_m``: the expert ignores vehicles and obstacles whose bumper gap to the ego
        exceeds this [m] (None: it sees every object in a lane, at any range -- the default)."""
        if perception_m is not None and not perception_m > 0:
            raise ValueError(f"perception_m must be > 0 or None, got {perception_m!r}")
        self.target_speed = float(target_speed)
        self.perception_m = float("inf") if perception_m is None else float(perception_m)
        self._ctrl: _ExpertController | None = None
        self._road = None

    def reset(self, env) -> None:
        u = env.unwrapped
        ego = u.vehicle
        c = _ExpertController(
            u.road,
            ego.position.copy(),
            ego.heading,
            ego.speed,
            target_lane_index=ego.lane_index,
            target_speed=min(self.target_speed, u.env_config.max_speed),
        )
        c.mirror_of = ego
        c.perception_m = self.perception_m
        c.timer = 0.0
        self._ctrl = c
        self._road = u.road

    @property
    def changing_lane(self) -> bool:
        """True while the expert's lane choice (MOBIL) differs from the lane the ego is in, i.e. it
        steers for a lane change (as of its last :meth:`act`; False before the first)."""
        c = self._ctrl
        return c is not None and c.target_lane_index[2] != c.lane_index[2]

    def act(self, env) -> np.ndarray:
        u = env.unwrapped
        if self._ctrl is None or self._road is not u.road:
            self.reset(env)
        c = self._ctrl
        ego = u.vehicle
        # mirror the ego
        c.position = ego.position.copy()
        c.heading = float(ego.heading)
        c.speed = float(ego.speed)
        c.route_s, c.route_d, c.route_block = ego.route_s, ego.route_d, ego.route_block
        c.lane_index, c.lane = ego.lane_index, ego.lane
        c.crashed = False
        tl = c.target_lane_index
        if tl[:2] != c.lane_index[:2]:
            c.target_lane_index = (c.lane_index[0], c.lane_index[1], tl[2])
        c.timer += u.dt
        c.change_lane_policy()
        steer = c.steering_control(c.target_lane_index)
        acc = c.longitudinal()
        cfg = u.env_config
        a = np.array([acc / cfg.max_accel, steer / cfg.max_steer], dtype=np.float32)
        return np.clip(a, -1.0, 1.0)
