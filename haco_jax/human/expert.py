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

Getting out (vehicle v2, which has a reverse gear; ``EnvConfig.vehicle``): when the car stands
with an object ahead in its path (:func:`haco_jax.envs.forecast.stands_against`: < 0.5 m/s,
within 2.5 m of bumper gap) -- against a cone, a broken-down car or a stopped car it touched, where driving on
would only push into it again -- the expert backs out: it holds the brake until the reverse gear
engages, reverses straight (steering to hold the road's heading) until it has backed
:data:`BACK_OUT_M` -- room for a lane change round the object -- or :data:`BACK_OUT_MAX_S` passed
or something is close behind, then shifts to forward and drives on as usual (MOBIL picks the free
lane; a lane change may start at standstill). :attr:`ExpertDriver.recovering` is True meanwhile.
With vehicle v1 it cannot reverse and only creeps, as before.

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
from highway_env.vehicle.objects import Obstacle

from haco_jax.envs.forecast import nearest_in_path, stands_against
from haco_jax.envs.traffic import DriverMixin

__all__ = ["ExpertDriver", "BACK_OUT_M", "BACK_OUT_MAX_S"]

BACK_OUT_M = 8.0  # [m] reversed before driving on
BACK_OUT_MAX_S = 6.0  # [s] the longest a back-out lasts (brake to engage the gear included)
BACK_OUT_HEADING_GAIN = 3.0  # steering [normalised] per radian of heading error while reversing
REAR_CLEAR_M = 1.0  # [m] bumper gap behind below which it stops reversing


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

    sees_static = True  # False: static objects are invisible to it (a test agent; per instance)

    def neighbours(self, lane_index):
        """As the traffic's, but objects whose bumper gap to the ego exceeds ``perception_m`` are
        not seen (None), as the agent's lidar does not see beyond its range (nor, for a test agent
        with ``sees_static`` False, static objects)."""
        return tuple(
            o
            if o is not None
            and self.bumper_gap(o) <= self.perception_m
            and (self.sees_static or not isinstance(o, Obstacle))
            else None
            for o in super().neighbours(lane_index)
        )


class ExpertDriver:
    """Rule-based expert: IDM + MOBIL + lane-following steering, mirrored onto the ego."""

    def __init__(
        self,
        target_speed: float = 16.0,
        perception_m: float | None = None,
        lane_change_min_gain: float | None = None,
        sees_static: bool = True,
    ):
        """``perception_m``: the expert ignores vehicles and obstacles whose bumper gap to the ego
        exceeds this [m] (None: it sees every object in a lane, at any range -- the default).

        For test agents (``experiments/probes/gate_sanity.py``), not for the copilot:
        ``lane_change_min_gain`` [m/s^2] replaces MOBIL's acceleration gain needed for a lane
        change (0.15; a large value keeps the lane unless it is blocked); ``sees_static=False``
        makes static objects invisible to it (it drives into cones and broken-down cars)."""
        if perception_m is not None and not perception_m > 0:
            raise ValueError(f"perception_m must be > 0 or None, got {perception_m!r}")
        self.lane_change_min_gain = lane_change_min_gain
        self.sees_static = bool(sees_static)
        self.target_speed = float(target_speed)
        self.perception_m = float("inf") if perception_m is None else float(perception_m)
        self._ctrl: _ExpertController | None = None
        self._road = None
        self._backout: dict | None = None  # the back-out in progress: start s [m], elapsed [s]

    @property
    def recovering(self) -> bool:
        """True while the expert backs the car out of a stop against an object (module docstring)."""
        return self._backout is not None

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
        c.sees_static = self.sees_static
        if self.lane_change_min_gain is not None:
            c.LANE_CHANGE_MIN_ACC_GAIN = float(self.lane_change_min_gain)
        c.timer = 0.0
        self._ctrl = c
        self._road = u.road
        self._backout = None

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
        if getattr(ego, "reverse_enabled", False):
            backout = self._back_out(u, ego, c)
            if backout is not None:
                return backout
        steer = c.steering_control(c.target_lane_index)
        acc = c.longitudinal()
        cfg = u.env_config
        if getattr(ego, "gear", 1) < 0:  # in reverse (e.g. the agent engaged it): shift back
            acc = max(acc, 0.5 * cfg.max_accel)
        a = np.array([acc / cfg.max_accel, steer / cfg.max_steer], dtype=np.float32)
        return np.clip(a, -1.0, 1.0)

    #: The names of :meth:`lane_keeping_actions`' alternatives, in order.
    ALTERNATIVES = ("keep", "left", "right", "hold")

    def lane_keeping_actions(self, env, line_tolerance: float = 0.25) -> dict[str, np.ndarray]:
        """Sound alternatives to :meth:`act`'s action in this state, for a copilot that accepts
        another safe line (call right after :meth:`act`, which mirrors the ego), by name
        (:data:`ALTERNATIVES`): ``"keep"`` the current lane (its lane-following steering, IDM
        behind its leader); ``"left"`` / ``"right"``, a change into that neighbour lane where
        MOBIL's safety criterion allows it (its steering, IDM behind that lane's leader);
        ``"hold"`` the current line while the car is within ``line_tolerance`` lane widths of
        its lane's centre (steering that follows the road's curvature at the current offset, the
        current lane's IDM). Each (2,) float32 in [-1, 1]; those that do not apply are left
        out; empty while backing out or before the first :meth:`act`."""
        c = self._ctrl
        if c is None or self._backout is not None:
            return {}
        u = env.unwrapped
        cfg = u.env_config
        ego = u.vehicle

        def follow(lane_index) -> tuple[float, np.ndarray]:
            front, _ = c.neighbours(lane_index)
            acc = min(max(c.idm(front), -c.ACC_MAX), c.ACC_MAX) / cfg.max_accel
            a = np.array([acc, c.steering_control(lane_index) / cfg.max_steer], dtype=np.float32)
            return acc, np.clip(a, -1.0, 1.0)

        acc, keep = follow(c.lane_index)
        out = {"keep": keep}
        for side in self._road.network.side_lanes(c.lane_index):
            if c.lane_change_safe(side):
                out["left" if side[2] < c.lane_index[2] else "right"] = follow(side)[1]
        route = u.route
        lane_id = route.lane_id_at(ego.route_d)
        if abs(ego.route_d - route.lane_center(lane_id)) <= line_tolerance * route.lane_width:
            # steady turning at the road's curvature k: heading rate v*k = v*sin(beta)/(L/2)
            k = route.curvature_at(ego.route_s)
            beta = np.arcsin(np.clip(k * 0.5 * ego.LENGTH, -1.0, 1.0))
            steer = np.arctan(2.0 * np.tan(beta)) / cfg.max_steer
            out["hold"] = np.clip(np.array([acc, steer], dtype=np.float32), -1.0, 1.0)
        return out

    # ------------------------------------------------------------------ getting out
    def _back_out(self, u, ego, c) -> np.ndarray | None:
        """The back-out action while one is due or under way (module docstring), else None."""
        b = self._backout
        if b is None:
            if not (ego.gear > 0 and stands_against(u)):
                return None
            b = self._backout = {"s0": float(ego.route_s), "t": 0.0}
        b["t"] += u.dt
        backed = b["s0"] - ego.route_s
        rear_gap, _ = nearest_in_path(u, ahead=False)
        if backed >= BACK_OUT_M or b["t"] >= BACK_OUT_MAX_S or (ego.gear < 0 and rear_gap < REAR_CLEAR_M):
            self._backout = None
            c.timer = c.LANE_CHANGE_DELAY  # re-choose the lane on the next step
            return None
        # reversing, a wheel turned right turns the nose left (vehicles.EgoVehicle): steering
        # with the heading error straightens the car
        herr = (ego.heading - u.route.heading_at(ego.route_s) + np.pi) % (2 * np.pi) - np.pi
        steer = float(np.clip(BACK_OUT_HEADING_GAIN * herr, -1.0, 1.0)) if ego.gear < 0 else 0.0
        return np.array([-1.0, steer], dtype=np.float32)
