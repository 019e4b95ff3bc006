"""NumPy observation of the SafeDriving env (no pandas): ego state, navigation, lidar.

Layout (``N_EGO_NAV = 20`` features, then ``lidar_beams`` values; default dim 260):

====  ==========================================================  =========
idx   feature                                                     bounds
====  ==========================================================  =========
0     speed / max_speed                                           [0, 1]
1     heading error to the road, wrapped, / pi                    [-1, 1]
2     lateral offset from the current lane's centre / lane_width  [-1, 1]
3     distance to the left road edge / 16 m                       [0, 1]
4     distance to the right road edge / 16 m                      [0, 1]
5     last action[0] (acceleration)                               [-1, 1]
6     last action[1] (steering)                                   [-1, 1]
7     offset from the road centre line / half road width          [-1, 1]
8-15  checkpoints on the centre line 10, 20, 40, 80 m ahead, in
      the ego frame (x forward, y right), each / its look-ahead   [-1, 1]
16-18 signed curvature (> 0 right) at s, s+25, s+50 m, x 30 m     [-1, 1]
19    remaining route length / route length                       [0, 1]
20-   lidar: distance to the nearest vehicle or obstacle along
      each of ``lidar_beams`` rays (beam 0 = ego heading, then
      clockwise on screen, i.e. towards the right), / range       [0, 1]
====  ==========================================================  =========
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

__all__ = ["N_EGO_NAV", "LOOKAHEADS", "observation_space", "Lidar", "ego_nav_features", "road_state"]

N_EGO_NAV = 20
LOOKAHEADS = (10.0, 20.0, 40.0, 80.0)
CURV_AHEAD = (0.0, 25.0, 50.0)
EDGE_NORM = 16.0
CURV_NORM = 30.0


def observation_space(lidar_beams: int) -> spaces.Box:
    low = -np.ones(N_EGO_NAV + lidar_beams, dtype=np.float32)
    high = np.ones(N_EGO_NAV + lidar_beams, dtype=np.float32)
    for i in (0, 3, 4, 19):
        low[i] = 0.0
    low[N_EGO_NAV:] = 0.0
    return spaces.Box(low=low, high=high, dtype=np.float32)


def _clip(x: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return lo if x < lo else hi if x > hi else x


def ego_nav_features(out: np.ndarray, ego, route, max_speed: float, last_action) -> None:
    """Fill ``out[:N_EGO_NAV]`` in place."""
    s, d = ego.route_s, ego.route_d
    hw = route.half_width
    w = route.lane_width
    lane_id = route.lane_id_at(d)
    road_h = route.heading_at(s)
    herr = (ego.heading - road_h + math.pi) % (2 * math.pi) - math.pi
    out[0] = _clip(ego.speed / max_speed, 0.0, 1.0)
    out[1] = _clip(herr / math.pi)
    out[2] = _clip((d - route.lane_center(lane_id)) / w)
    out[3] = _clip((d + hw) / EDGE_NORM, 0.0, 1.0)
    out[4] = _clip((hw - d) / EDGE_NORM, 0.0, 1.0)
    out[5] = _clip(float(last_action[0]))
    out[6] = _clip(float(last_action[1]))
    out[7] = _clip(d / hw)
    c, sn = math.cos(ego.heading), math.sin(ego.heading)
    px, py = ego.position[0], ego.position[1]
    for j, la in enumerate(LOOKAHEADS):
        p = route.point_at(s + la)
        dx, dy = p[0] - px, p[1] - py
        out[8 + 2 * j] = _clip((dx * c + dy * sn) / la)
        out[9 + 2 * j] = _clip((-dx * sn + dy * c) / la)
    for j, la in enumerate(CURV_AHEAD):
        out[16 + j] = _clip(route.curvature_at(s + la) * CURV_NORM)
    out[19] = _clip(1.0 - s / route.length, 0.0, 1.0)


def road_state(ego, route) -> dict:
    """Ground-truth road geometry of ``ego`` on ``route`` (metres / radians): route coordinates,
    lane, lane offset, edge distances, heading error, road dimensions and curvature."""
    d = ego.route_d
    lane_id = route.lane_id_at(d)
    herr = (ego.heading - route.heading_at(ego.route_s) + math.pi) % (2 * math.pi) - math.pi
    return {
        "s": float(ego.route_s),
        "d": float(d),
        "lane_id": lane_id,
        "lane_offset": float(d - route.lane_center(lane_id)),
        "dist_left_edge": float(d + route.half_width),
        "dist_right_edge": float(route.half_width - d),
        "heading_error": float(herr),
        "half_width": float(route.half_width),
        "lane_width": float(route.lane_width),
        "num_lanes": int(route.num_lanes),
        "route_length": float(route.length),
        "curvature": float(route.curvature_at(ego.route_s)),
    }


class Lidar:
    """Vectorised 2-D lidar over oriented rectangles (vehicles and obstacles)."""

    def __init__(self, beams: int, max_range: float):
        self.beams = beams
        self.range = float(max_range)
        self.angles = np.arange(beams) * (2 * np.pi / beams)
        self._cos = np.cos(self.angles)
        self._sin = np.sin(self.angles)
        self._half_step = np.pi / beams
        self.last = np.ones(beams)  # last normalised scan (for rendering)

    def scan(self, ego, pos, hd, hl, hw, out: np.ndarray) -> None:
        """Write normalised distances (1 = nothing within range) into ``out`` (beams,).

        ``pos`` (M, 2) world centres, ``hd`` headings, ``hl`` / ``hw`` half lengths / widths of
        the boxes to scan (the ego excluded)."""
        rng = self.range
        out[:] = 1.0
        self.last = out
        if len(pos) == 0:
            return
        pos = pos - ego.position
        near = np.einsum("ij,ij->i", pos, pos) < (rng + hl + hw) ** 2
        if not near.any():
            return
        if not near.all():
            pos, hd, hl, hw = pos[near], hd[near], hl[near], hw[near]
        c, s = np.cos(hd), np.sin(hd)
        # angular culling: only (beam, box) pairs whose beam passes within the box's bounding
        # circle are ray-cast
        dist_c = np.sqrt(np.einsum("ij,ij->i", pos, pos))
        rad = np.sqrt(hl * hl + hw * hw)
        half_ang = np.arcsin(np.minimum(rad / np.maximum(dist_c, 1e-6), 1.0)) + self._half_step
        rel_ang = np.arctan2(pos[:, 1], pos[:, 0]) - ego.heading
        diff = np.abs((self.angles[:, None] - rel_ang[None, :] + np.pi) % (2 * np.pi) - np.pi)
        bi, mi = np.nonzero(diff <= half_ang[None, :])
        if len(bi):
            c, s = c[mi], s[mi]
            px, py = pos[mi, 0], pos[mi, 1]
            hl, hw = hl[mi], hw[mi]
            # slab test in the box frame: ray origin (the ego) and beam direction rotated
            ox = -(px * c + py * s)
            oy = px * s - py * c
            ga = self.angles[bi] + ego.heading
            ux, uy = np.cos(ga), np.sin(ga)
            bx = ux * c + uy * s
            by = uy * c - ux * s
            bx[np.abs(bx) < 1e-12] = 1e-12
            by[np.abs(by) < 1e-12] = 1e-12
            ix = 1.0 / bx
            iy = 1.0 / by
            t1 = (-hl - ox) * ix
            t2 = (hl - ox) * ix
            t3 = (-hw - oy) * iy
            t4 = (hw - oy) * iy
            tmin = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
            tmax = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
            r = np.where((tmax >= tmin) & (tmax > 0.0), np.maximum(tmin, 0.0), rng)
            np.minimum.at(out, bi, np.minimum(r * (1.0 / rng), 1.0).astype(out.dtype))
        self.last = out
