"""Procedural routes: a scene seed -> a chain of road blocks built from highway-env lanes.

A route is a single chain of blocks ``b0 -> b1 -> ... -> bK`` (highway-env road-network nodes),
each block holding ``num_lanes`` parallel lanes of width ``lane_width``. Block kinds: ``straight``,
``curve_left``, ``curve_right`` (one circular arc) and ``s_bend`` (two opposite arcs, stored as two
blocks). The first block is always a straight (the spawn area).

Conventions (highway-env's): world y points *down* on screen; lateral coordinates grow to the
driver's right; lane 0 is the leftmost lane; positive steering turns right (heading increases).
Route (Frenet) coordinates: ``s`` = arc length along the road centre line from the start,
``d`` = signed lateral offset from the centre line (> 0 = right). The left road edge is at
``d = -half_width``, the right one at ``d = +half_width``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

__all__ = ["Block", "Route", "generate_route"]

POLY_STEP = 1.0  # [m] spacing of the dense centre-line polyline


@dataclass
class Block:
    kind: str  # "straight" | "curve_left" | "curve_right" (s_bend halves are curves)
    start: np.ndarray  # centre-line start point
    heading: float  # centre-line heading at start
    length: float  # centre-line length [m]
    radius: float = 0.0  # centre-line radius (curves)
    angle: float = 0.0  # signed heading change (>0 right)
    group: str = ""  # "s_bend" for the halves of an S-bend, else the kind
    center_lane: AbstractLane | None = None  # centre line as a lane (not in the network)


@dataclass
class Route:
    """Geometry of one scene's road (see module docstring for conventions)."""

    blocks: list[Block]
    num_lanes: int
    lane_width: float
    speed_limit: float
    network: RoadNetwork = field(repr=False, default=None)
    # derived
    block_s0: np.ndarray = field(repr=False, default=None)  # cumulative start s of each block
    length: float = 0.0
    poly_xy: np.ndarray = field(repr=False, default=None)  # (P, 2) centre-line points every 1 m
    poly_heading: np.ndarray = field(repr=False, default=None)  # (P,)
    poly_curvature: np.ndarray = field(repr=False, default=None)  # (P,) signed, >0 right
    poly_s: np.ndarray = field(repr=False, default=None)  # (P,)

    # ---------------------------------------------------------------------------------------
    @property
    def half_width(self) -> float:
        return 0.5 * self.num_lanes * self.lane_width

    @property
    def num_blocks(self) -> int:
        return len(self.blocks)

    def lane_center(self, lane_id: int) -> float:
        """Lateral offset ``d`` of lane ``lane_id``'s centre."""
        return (lane_id - 0.5 * (self.num_lanes - 1)) * self.lane_width

    def lane_id_at(self, d: float) -> int:
        i = int(math.floor((d + self.half_width) / self.lane_width))
        return min(max(i, 0), self.num_lanes - 1)

    def lane_index(self, block: int, lane_id: int) -> tuple[str, str, int]:
        return (f"b{block}", f"b{block + 1}", lane_id)

    def block_of_s(self, s: float) -> int:
        k = int(np.searchsorted(self.block_s0, s, side="right")) - 1
        return min(max(k, 0), len(self.blocks) - 1)

    def frenet(self, position, hint: int = 0) -> tuple[float, float, int]:
        """World position -> ``(s, d, block)``. ``hint`` is the block to try first."""
        nb = len(self.blocks)
        hint = min(max(hint, 0), nb - 1)
        for k in (hint, hint + 1, hint - 1, hint + 2):
            if 0 <= k < nb:
                blk = self.blocks[k]
                s_loc, d = blk.center_lane.local_coordinates(position)
                lo = -1e-6 if k > 0 else -1e9
                hi = blk.length + 1e-6 if k < nb - 1 else 1e9
                if lo <= s_loc <= hi and abs(d) < 60.0:
                    return float(self.block_s0[k] + s_loc), float(d), k
        # fallback: nearest polyline point
        dist2 = np.sum((self.poly_xy - np.asarray(position)[None, :2]) ** 2, axis=1)
        i = int(np.argmin(dist2))
        k = self.block_of_s(self.poly_s[i])
        blk = self.blocks[k]
        s_loc, d = blk.center_lane.local_coordinates(position)
        return float(self.block_s0[k] + s_loc), float(d), k

    def frenet_many(self, points: np.ndarray, s_guess: float, window: float = 80.0):
        """Vectorised projection of ``points`` (N, 2) on the polyline near ``s_guess``.

        Returns ``(s, d)`` arrays; accuracy ~ a few cm (1-m polyline, linear refinement)."""
        P = len(self.poly_s)
        i0 = max(int((s_guess - window) / POLY_STEP), 0)
        i1 = min(int((s_guess + window) / POLY_STEP) + 2, P)
        xy = self.poly_xy[i0:i1]
        diff = points[:, None, :] - xy[None, :, :]
        j = np.argmin(np.einsum("nij,nij->ni", diff, diff), axis=1)
        h = self.poly_heading[i0:i1][j]
        dv = diff[np.arange(len(points)), j]
        c, sn = np.cos(h), np.sin(h)
        ds = dv[:, 0] * c + dv[:, 1] * sn
        d = -dv[:, 0] * sn + dv[:, 1] * c
        return self.poly_s[i0:i1][j] + ds, d

    def point_at(self, s: float) -> np.ndarray:
        i = int(round(min(max(s, 0.0), self.length) / POLY_STEP))
        return self.poly_xy[min(i, len(self.poly_xy) - 1)]

    def heading_at(self, s: float) -> float:
        i = int(round(min(max(s, 0.0), self.length) / POLY_STEP))
        return float(self.poly_heading[min(i, len(self.poly_heading) - 1)])

    def curvature_at(self, s: float) -> float:
        i = int(round(min(max(s, 0.0), self.length) / POLY_STEP))
        return float(self.poly_curvature[min(i, len(self.poly_curvature) - 1)])

    def describe(self) -> list[str]:
        return [
            f"{b.kind}(L={b.length:.0f}m"
            + (f",R={b.radius:.0f}m,{math.degrees(b.angle):+.0f}deg" if b.radius else "")
            + ")"
            for b in self.blocks
        ]


# -------------------------------------------------------------------------------------------
def _lane_for_block(blk: Block, offset: float, width: float, line_types, speed_limit):
    h = blk.heading
    t = np.array([math.cos(h), math.sin(h)])
    n = np.array([-math.sin(h), math.cos(h)])  # lateral (driver's right on screen)
    if blk.kind == "straight":
        start = blk.start + offset * n
        return StraightLane(start, start + blk.length * t, width=width, line_types=line_types, speed_limit=speed_limit)
    if blk.kind == "curve_right":  # clockwise on screen, heading increases
        center = blk.start + blk.radius * n
        phase0 = h - math.pi / 2
        return CircularLane(
            center,
            blk.radius - offset,
            phase0,
            phase0 + abs(blk.angle),
            clockwise=True,
            width=width,
            line_types=line_types,
            speed_limit=speed_limit,
        )
    # curve_left
    center = blk.start - blk.radius * n
    phase0 = h + math.pi / 2
    return CircularLane(
        center,
        blk.radius + offset,
        phase0,
        phase0 - abs(blk.angle),
        clockwise=False,
        width=width,
        line_types=line_types,
        speed_limit=speed_limit,
    )


def _block_end(blk: Block) -> tuple[np.ndarray, float]:
    lane = blk.center_lane
    return lane.position(blk.length, 0.0), float(lane.heading_at(blk.length))


def generate_route(seed: int, cfg) -> tuple[Route, np.random.Generator]:
    """Draw a route from ``seed`` with the knobs of ``cfg`` (an ``EnvConfig``).

    Returns the route and the scene RNG (continued: the caller draws obstacles/traffic from it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5AFE]))
    lo, hi = cfg.lanes_range
    counts = np.arange(lo, hi + 1)
    weights = np.where(counts == 3, 3.0, 1.0)
    num_lanes = int(rng.choice(counts, p=weights / weights.sum()))
    lane_width = float(rng.uniform(*cfg.lane_width_range))
    n_blocks = int(rng.integers(cfg.num_blocks_range[0], cfg.num_blocks_range[1] + 1))

    specs: list[tuple[str, float, float, str]] = [("straight", cfg.start_straight_length, 0.0, "straight")]
    heading_rel = 0.0  # heading relative to the start, kept within +-80 deg (no self-crossing)
    max_rel = math.radians(80.0)
    min_radius = max(cfg.curve_radius_range[0], 0.5 * num_lanes * lane_width + 15.0)
    prev = "straight"
    for _ in range(n_blocks):
        kinds = ["straight", "curve", "s_bend"]
        p = np.array([0.25, 0.5, 0.25])
        if prev == "straight":
            p = np.array([0.1, 0.6, 0.3])
        kind = str(rng.choice(kinds, p=p))
        if kind == "straight":
            specs.append(("straight", float(rng.uniform(*cfg.straight_length_range)), 0.0, "straight"))
        elif kind == "curve":
            radius = float(rng.uniform(min_radius, max(cfg.curve_radius_range[1], min_radius)))
            ang = math.radians(float(rng.uniform(*cfg.curve_angle_range)))
            sign = 1.0 if rng.random() < 0.5 else -1.0
            if abs(heading_rel + sign * ang) > max_rel:
                sign = -sign
            if abs(heading_rel + sign * ang) > max_rel:
                ang = max(max_rel - abs(heading_rel), math.radians(10.0))
                sign = -math.copysign(1.0, heading_rel) if heading_rel else sign
            heading_rel += sign * ang
            specs.append(
                (
                    "curve_right" if sign > 0 else "curve_left",
                    radius,
                    sign * ang,
                    "curve_right" if sign > 0 else "curve_left",
                )
            )
        else:
            radius = float(rng.uniform(min_radius, max(cfg.curve_radius_range[1], min_radius)))
            ang = 0.6 * math.radians(float(rng.uniform(*cfg.curve_angle_range)))
            sign = 1.0 if rng.random() < 0.5 else -1.0
            if abs(heading_rel + sign * ang) > max_rel:
                sign = -sign
            for sg in (sign, -sign):
                heading_rel += sg * ang
                specs.append(("curve_right" if sg > 0 else "curve_left", radius, sg * ang, "s_bend"))
        prev = kind

    # build blocks
    blocks: list[Block] = []
    pos = np.zeros(2)
    heading = 0.0
    for kind, a, ang, group in specs:
        if kind == "straight":
            blk = Block("straight", pos.copy(), heading, a, group=group)
        else:
            blk = Block(kind, pos.copy(), heading, a * abs(ang), radius=a, angle=ang, group=group)
        blk.center_lane = _lane_for_block(blk, 0.0, num_lanes * lane_width, None, cfg.max_speed)
        blk.length = float(blk.center_lane.length)
        blocks.append(blk)
        pos, heading = _block_end(blk)
        pos = np.array(pos, dtype=float)

    net = RoadNetwork()
    for k, blk in enumerate(blocks):
        for i in range(num_lanes):
            left = LineType.CONTINUOUS if i == 0 else LineType.STRIPED
            right = LineType.CONTINUOUS if i == num_lanes - 1 else LineType.NONE
            off = (i - 0.5 * (num_lanes - 1)) * lane_width
            lane = _lane_for_block(blk, off, lane_width, [left, right], cfg.max_speed)
            net.add_lane(f"b{k}", f"b{k + 1}", lane)

    route = Route(blocks=blocks, num_lanes=num_lanes, lane_width=lane_width, speed_limit=cfg.max_speed, network=net)
    s0 = np.zeros(len(blocks))
    acc = 0.0
    for k, blk in enumerate(blocks):
        s0[k] = acc
        acc += blk.length
    route.block_s0 = s0
    route.length = float(acc)
    # dense polyline
    ss = np.arange(0.0, acc + 1e-9, POLY_STEP)
    xy = np.zeros((len(ss), 2))
    hd = np.zeros(len(ss))
    cv = np.zeros(len(ss))
    for j, s in enumerate(ss):
        k = min(int(np.searchsorted(s0, s, side="right")) - 1, len(blocks) - 1)
        blk = blocks[k]
        loc = s - s0[k]
        xy[j] = blk.center_lane.position(loc, 0.0)
        hd[j] = blk.center_lane.heading_at(loc)
        cv[j] = 0.0 if blk.kind == "straight" else math.copysign(1.0 / blk.radius, blk.angle)
    route.poly_s, route.poly_xy, route.poly_heading, route.poly_curvature = ss, xy, hd, cv
    return route, rng
