"""The SafeDriving road: highway-env's ``Road`` with cached route coordinates and ego contacts.

``FastRoad.neighbour_vehicles`` finds leaders/followers from a per-step cache of route coordinates
(which also works across block boundaries); collision checks run only for the ego, and only for
objects that a vectorised distance test marks as close. Re-exported by
:mod:`haco_jax.envs.vehicles`.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.objects import Landmark

from haco_jax.envs.route import Route

__all__ = ["FastRoad"]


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
