"""Road and vehicle classes of the SafeDriving benchmark (subclasses of highway-env's).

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
from highway_env import utils
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle

from haco_jax.envs.route import Route

__all__ = ["FastRoad", "EgoVehicle", "TrafficVehicle", "BrokenDownCar", "Cone", "DestinationMarker"]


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
    """The controlled car: highway-env's kinematic bicycle model, speed clipped to [0, MAX_SPEED].

    ``action`` is a dict ``{"acceleration": m/s^2, "steering": rad}`` set by the env each step."""

    MAX_SPEED = 25.0
    MIN_SPEED = 0.0

    def __init__(self, road, position, heading: float = 0, speed: float = 0, target_speed: float = 16.0):
        super().__init__(road, position, heading, speed)
        # highway-env pitfall: traffic MOBIL reads ego.target_speed when predicting its braking
        self.target_speed = float(target_speed)
        self.color = (50, 200, 0)  # green, as highway-env's ego
        self.last_action = np.zeros(2, dtype=np.float32)
        self._update_route_coords()

    def step(self, dt: float) -> None:
        if self.crashed:
            steer, acc = 0.0, -1.0 * self.speed
        else:
            steer = float(self.action["steering"])
            acc = float(self.action["acceleration"])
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
        self.speed = min(max(v + acc * dt, self.MIN_SPEED), self.MAX_SPEED)
        self.on_state_update()

    def on_state_update(self) -> None:
        if self.road is not None:
            self._update_route_coords()


class DriverMixin(_RouteMixin):
    """IDM + MOBIL decisions shared by traffic and the expert (on top of ``IDMVehicle``).

    Differences from highway-env's ``IDMVehicle``: a lane change may start at low speed (so a car
    stopped behind an obstacle can leave), candidates with a car right beside are rejected, and
    while changing lane a *static* obstacle in the old lane only constrains the speed with a short
    jam distance (highway-env takes ``min`` of both lanes' IDM, which deadlocks at standstill)."""

    STATIC_GAP = 12.0  # [m] bumper gap kept to a static obstacle (room to steer around it)

    def idm(self, front, jam: float | None = None) -> float:
        v = max(self.speed, 0.0)
        v0 = max(min(self.target_speed, self.lane.speed_limit or 1e9), 0.01)
        acc = self.COMFORT_ACC_MAX * (1.0 - (v / v0) ** self.DELTA)
        if front is not None:
            gap = max(front.route_s - self.route_s, 0.01)
            fv = front.speed * math.cos(front.heading - self.heading)
            if jam is not None:
                d0 = jam
            elif isinstance(front, Obstacle):
                d0 = 0.5 * (self.LENGTH + front.LENGTH) + self.STATIC_GAP
            else:
                d0 = self.DISTANCE_WANTED
            star = (
                d0
                + v * self.TIME_WANTED
                + v * (v - fv) / (2.0 * math.sqrt(-self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN))
            )
            acc -= self.COMFORT_ACC_MAX * (max(star, 0.0) / gap) ** 2
        return acc

    def longitudinal(self) -> float:
        road = self.road
        front, _ = road.neighbour_vehicles(self, self.lane_index)
        if self.lane_index != self.target_lane_index:
            f2, _ = road.neighbour_vehicles(self, self.target_lane_index)
            acc = self.idm(f2)
            if front is not None:
                if isinstance(front, Obstacle) and front is not f2:
                    # static obstacle in the lane we are leaving: creep past it with a short jam
                    # gap while our body still overlaps it laterally, then ignore it
                    if abs(self.route_d - front.route_d) < 0.5 * (self.WIDTH + front.WIDTH) + 0.3:
                        jam = 0.5 * (self.LENGTH + front.LENGTH) + 1.0
                        acc = min(acc, self.idm(front, jam=jam))
                else:
                    acc = min(acc, self.idm(front))
        else:
            acc = self.idm(front)
        return min(max(acc, -self.ACC_MAX), self.ACC_MAX)

    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index:
            return
        if not utils.do_every(self.LANE_CHANGE_DELAY, self.timer):
            return
        self.timer = 0
        best, best_gain = None, -np.inf
        for lane_index in self.road.network.side_lanes(self.lane_index):
            ok, gain = self.mobil_gain(lane_index)
            if ok and gain > best_gain:
                best, best_gain = lane_index, gain
        if best is not None:
            self.target_lane_index = best

    def mobil_gain(self, lane_index) -> tuple[bool, float]:
        road = self.road
        new_preceding, new_following = road.neighbour_vehicles(self, lane_index)
        if new_following is not None:
            if self.route_s - new_following.route_s < 0.5 * (self.LENGTH + new_following.LENGTH) + 3.0:
                return False, 0.0  # someone right beside / just behind in that lane
            if isinstance(new_following, DriverMixin):
                new_following_pred_a = new_following.idm(self)
            else:
                new_following_pred_a = IDMVehicle.acceleration(self, new_following, self)
            if new_following_pred_a < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
                return False, 0.0
        if (
            new_preceding is not None
            and new_preceding.route_s - self.route_s < 0.5 * (self.LENGTH + new_preceding.LENGTH) + 2.0
        ):
            return False, 0.0  # someone right beside / just ahead in that lane
        old_preceding, _ = road.neighbour_vehicles(self, self.lane_index)
        gain = self.idm(new_preceding) - self.idm(old_preceding)
        return gain >= self.LANE_CHANGE_MIN_ACC_GAIN, float(gain)


class TrafficVehicle(DriverMixin, IDMVehicle):
    """IDM/MOBIL traffic with our own (class-level, never shared) parameters."""

    COMFORT_ACC_MAX = 3.0
    COMFORT_ACC_MIN = -5.0
    TIME_WANTED = 1.5
    DISTANCE_WANTED = 5.0 + Vehicle.LENGTH
    POLITENESS = 0.0
    LANE_CHANGE_MIN_ACC_GAIN = 0.2
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0
    LANE_CHANGE_DELAY = 1.0

    def __init__(
        self,
        road,
        position,
        heading: float = 0,
        speed: float = 0,
        target_lane_index=None,
        target_speed=None,
        route=None,
        enable_lane_change: bool = True,
        timer=None,
    ):
        super().__init__(
            road, position, heading, speed, target_lane_index, target_speed, route, enable_lane_change, timer
        )
        self._update_route_coords()
        self.target_lane_index = self.lane_index

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:  # IDM braking at standstill must not make traffic reverse
            self.speed = 0.0

    def act(self, action=None) -> None:
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steer = self.steering_control(self.target_lane_index)
        self.action = {
            "steering": min(max(steer, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE),
            "acceleration": self.longitudinal(),
        }

    def on_state_update(self) -> None:
        if self.road is not None:
            self._update_route_coords()
            if self.road.record_history:
                self.history.appendleft(self.create_from(self))


class FastRoad(Road):
    """A highway-env ``Road`` aware of the ``Route``, with cached route coordinates.

    After each ``step``, ``ego_contacts`` holds the ids of the objects the ego touched in it
    (overlapping bodies, or highway-env's push-back of two bodies about to overlap applied to
    the ego in that step); the env turns them into contact events."""

    LANE_MARGIN = 0.0  # an object counts in a lane if its body overlaps it by more than this [m]

    def __init__(self, route: Route, np_random=None, record_history: bool = False):
        super().__init__(
            network=route.network, vehicles=[], road_objects=[], np_random=np_random, record_history=record_history
        )
        self.route = route
        self._objs: list = []
        self._index: dict[int, int] = {}
        self._s = np.zeros(0)
        self._d = np.zeros(0)
        self._hw = np.zeros(0)
        self._not_ego = np.zeros(0, dtype=bool)
        self.ego = None
        self.ego_contacts: set[int] = set()  # ids of the objects the ego touched in the last step
        self._ego_impact_from: set[int] = set()  # ids whose push the ego takes in its next step

    # --------------------------------------------------------------------------------------
    def refresh_cache(self) -> None:
        objs = [v for v in self.vehicles] + [o for o in self.objects if not isinstance(o, Landmark)]
        self._objs = objs
        self._index = {id(o): i for i, o in enumerate(objs)}
        self._s = np.fromiter((o.route_s for o in objs), float, len(objs))
        self._d = np.fromiter((o.route_d for o in objs), float, len(objs))
        self._hw = np.fromiter((0.5 * o.WIDTH for o in objs), float, len(objs))
        self._hl = np.fromiter((0.5 * o.LENGTH for o in objs), float, len(objs))
        self._hd = np.fromiter((o.heading for o in objs), float, len(objs))
        self._pos = np.array([o.position for o in objs]) if objs else np.zeros((0, 2))
        self._not_ego = np.array([o is not self.ego for o in objs], dtype=bool)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        lane_index = lane_index or vehicle.lane_index
        if not lane_index or not hasattr(vehicle, "route_s"):
            return super().neighbour_vehicles(vehicle, lane_index)
        r = self.route
        center = r.lane_center(lane_index[2])
        ds = self._s - vehicle.route_s
        # an object is in the lane if its body overlaps the lane (+ a small margin)
        mask = np.abs(self._d - center) <= 0.5 * r.lane_width + self._hw + self.LANE_MARGIN
        i = self._index.get(id(vehicle))
        if i is not None:
            mask[i] = False
        mirror = getattr(vehicle, "mirror_of", None)
        if mirror is not None:
            j = self._index.get(id(mirror))
            if j is not None:
                mask[j] = False
        front = mask & (ds >= 0)
        rear = mask & (ds < 0)
        vf = vr = None
        if front.any():
            idx = np.flatnonzero(front)
            vf = self._objs[idx[np.argmin(ds[idx])]]
        if rear.any():
            idx = np.flatnonzero(rear)
            vr = self._objs[idx[np.argmax(ds[idx])]]
        return vf, vr

    def act(self) -> None:
        for vehicle in self.vehicles:
            if vehicle is not self.ego:
                vehicle.act()

    def step(self, dt: float) -> None:
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        # remove traffic that drove past the end of the route
        end = self.route.length + 15.0
        if any(v.route_s > end for v in vehicles if v is not self.ego):
            self.vehicles = vehicles = [v for v in vehicles if v is self.ego or v.route_s <= end]
        self.refresh_cache()
        # collisions: only the ego's are simulated (traffic does not crash into traffic or
        # obstacles, as in highway-fast); vectorised broad phase over the cache, then
        # highway-env's exact polygon test
        ego = self.ego
        if ego is None:
            return
        # Contacts of this step: the objects whose push (``impact``, set by the previous step's
        # check because the bodies were about to overlap) the ego just took in ``ego.step``,
        # and those it overlaps now. ``ego.crashed`` / ``ego.impact`` end as highway-env sets them.
        contacts = self._ego_impact_from
        self._ego_impact_from = set()
        if len(self._objs) > 1:
            diff = self._pos - ego.position
            dist2 = np.einsum("ij,ij->i", diff, diff)
            thresh = 0.5 * ego.diagonal + 3.5 + abs(ego.speed) * dt + 40.0 * dt
            for i in np.flatnonzero(dist2 < thresh * thresh).tolist():
                o = self._objs[i]
                if o is not ego:
                    crashed, impact = ego.crashed, ego.impact
                    ego.crashed, ego.impact = False, None
                    ego.handle_collisions(o, dt)
                    if ego.crashed:
                        contacts.add(id(o))
                    if ego.impact is None:
                        ego.impact = impact
                    else:
                        self._ego_impact_from.add(id(o))
                    ego.crashed = ego.crashed or crashed
        self.ego_contacts = contacts
