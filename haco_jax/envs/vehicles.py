"""Road and vehicle classes of the SafeDriving benchmark (subclasses of highway-env's).

Here: the route-coordinate mixin, the static objects (``BrokenDownCar``, ``Cone``,
``DestinationMarker``) and the ego (``EgoVehicle``). Traffic (``DriverMixin``, ``TrafficVehicle``)
is in :mod:`haco_jax.envs.traffic`, the road (``FastRoad``) in :mod:`haco_jax.envs.fast_road`;
both are re-exported here.

Speed-ups over stock highway-env (same physics):
- every object carries its route coordinates (``route_s``, ``route_d``, ``route_block``); the lane
  of a vehicle is found in O(1) from them instead of scanning every lane of the network;
- ``FastRoad.neighbour_vehicles`` finds leaders/followers from a per-step cache of route
  coordinates (which also works across block boundaries);
- collision checks run only for pairs that a vectorised distance test marks as close.
IDM parameters are class attributes of *our* subclasses; highway-env classes are never mutated.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle

from haco_jax.envs.route import Route

__all__ = ["EgoVehicle", "BrokenDownCar", "Cone", "DestinationMarker"]


class _RouteMixin:
    """Keeps route coordinates up to date and finds the lane from them."""

    route_s: float = 0.0
    route_d: float = 0.0
    route_block: int = 0

    def _update_route_coords(self) -> None:
        road = self.road
        r: Route = road.route
        s, d, k = r.frenet(self.position, self.route_block)
        self.route_s, self.route_d, self.route_block = s, d, k
        self.lane_index = r.lane_index(k, r.lane_id_at(d))
        self.lane = road.network.get_lane(self.lane_index)

    def bumper_gap(self, other) -> float:
        """Bumper-to-bumper distance [m] to ``other`` along the route (negative when they overlap)."""
        return abs(other.route_s - self.route_s) - 0.5 * (self.LENGTH + other.LENGTH)

    def lane_distance_to(self, other, lane=None) -> float:
        if other is None:
            return np.nan
        if lane is None and hasattr(other, "route_s"):
            return other.route_s - self.route_s
        return super().lane_distance_to(other, lane)


class _StaticMixin(_RouteMixin):
    def _init_static(self):
        if self.road is not None and getattr(self.road, "route", None) is not None:
            self._update_route_coords()


class BrokenDownCar(_StaticMixin, Obstacle):
    LENGTH = 4.6
    WIDTH = 1.9

    def __init__(self, road, position, heading: float = 0, speed: float = 0):
        super().__init__(road, position, heading, speed)
        self._init_static()


class Cone(_StaticMixin, Obstacle):
    LENGTH = 0.6
    WIDTH = 0.6

    def __init__(self, road, position, heading: float = 0, speed: float = 0):
        super().__init__(road, position, heading, speed)
        self._init_static()


class DestinationMarker(Landmark):
    """Non-solid marker drawn at the end of the route (ignored by lidar, traffic and costs)."""

    LENGTH = 2.0
    WIDTH = 2.0

    def __init__(self, road, position, heading: float = 0, speed: float = 0):
        super().__init__(road, position, heading, speed)
        self.collidable = False


class EgoVehicle(_RouteMixin, Vehicle):
    """The controlled car: highway-env's kinematic bicycle model.

    ``action`` is a dict ``{"acceleration": m/s^2, "steering": rad}`` set by the env each step.

    Two vehicle versions (``EnvConfig.vehicle``; the scene sets :attr:`reverse_enabled`):

    * ``v1``: speed clipped to [0, MAX_SPEED], no reverse. A car stopped against an object can only
      creep forward into it (the bicycle turns in proportion to the distance it travels).
    * ``v2`` (default): an automatic gearbox with a low-speed reverse, as a real car has. Stopped
      (speed <= :data:`STOPPED_SPEED`) with the brake held (acceleration <= ``engage_accel``, i.e.
      action[0] <= -0.5) for :data:`REVERSE_ENGAGE_S` seconds, the reverse gear engages
      (:attr:`gear` = -1); in reverse a negative acceleration drives backwards, up to
      :data:`REVERSE_MAX_SPEED`, a positive one brakes, and at standstill a positive one shifts
      back to forward. The same kinematics both ways, so steering while reversing turns the car's
      nose the other way.
    """

    MAX_SPEED = 25.0
    MIN_SPEED = 0.0
    REVERSE_MAX_SPEED = 3.0  # [m/s]
    REVERSE_ENGAGE_S = 1.0  # [s] of brake held at standstill before the reverse gear engages
    STOPPED_SPEED = 0.05  # [m/s]

    def __init__(self, road, position, heading: float = 0, speed: float = 0, target_speed: float = 16.0):
        super().__init__(road, position, heading, speed)
        # highway-env pitfall: traffic MOBIL reads ego.target_speed when predicting its braking
        self.target_speed = float(target_speed)
        self.color = (50, 200, 0)  # green, as highway-env's ego
        self.last_action = np.zeros(2, dtype=np.float32)
        self.reverse_enabled = False  # vehicle v2 (set by the scene)
        self.engage_accel = -2.5  # [m/s^2] the brake that engages reverse at standstill (scene: -0.5 * max_accel)
        self.gear = 1  # 1 forward, -1 reverse
        self.brake_hold_s = 0.0  # [s] brake held at standstill in forward gear
        self._update_route_coords()

    def next_speed(self, v: float, acc: float, dt: float, gear: int | None = None) -> float:
        """Speed [m/s] after ``dt`` s of acceleration ``acc`` from ``v`` in ``gear`` (default the
        current one): clipped to [0, MAX_SPEED] forward, [-REVERSE_MAX_SPEED, 0] in reverse."""
        if (self.gear if gear is None else gear) > 0:
            return min(max(v + acc * dt, self.MIN_SPEED), self.MAX_SPEED)
        return min(max(v + acc * dt, -self.REVERSE_MAX_SPEED), 0.0)

    def _shift(self, v: float, acc: float, dt: float) -> None:
        """The gearbox of vehicle v2 (class docstring), after a step that started at speed ``v``."""
        if not self.reverse_enabled:
            return
        if self.gear > 0:
            braking = v <= self.STOPPED_SPEED and acc <= self.engage_accel
            self.brake_hold_s = self.brake_hold_s + dt if braking else 0.0
            if self.brake_hold_s >= self.REVERSE_ENGAGE_S - 1e-9:
                self.gear, self.brake_hold_s, self.speed = -1, 0.0, 0.0
        elif self.speed >= 0.0 and acc > 0.0:
            self.gear, self.speed = 1, 0.0

    def step(self, dt: float) -> None:
        command = float(self.action["acceleration"]) if self.action else 0.0
        if self.crashed:
            steer, acc = 0.0, -1.0 * self.speed
        else:
            steer, acc = float(self.action["steering"]), command
        beta = math.atan(0.5 * math.tan(steer))
        v = self.speed
        h = self.heading + beta
        self.position[0] += v * math.cos(h) * dt
        self.position[1] += v * math.sin(h) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += v * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed = self.next_speed(v, acc, dt)
        self._shift(v, command, dt)  # the driver's pedal works the gearbox, also in contact
        self.on_state_update()

    def on_state_update(self) -> None:
        if self.road is not None:
            self._update_route_coords()
