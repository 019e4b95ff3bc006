"""`EnvConfig`: every knob of the SafeDriving benchmark, with documented defaults.

This dataclass is the single source of truth for environment settings (``haco_jax.config``
re-exports it). It is frozen; derive variants with ``dataclasses.replace(cfg, field=value)`` or
``make_env(cfg, field=value)``. ``__post_init__`` validates every field and raises ``ValueError``
naming the field and its allowed range.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from haco_jax.config.env_checks import validate_env_config

__all__ = ["EnvConfig", "SPLITS", "OBSERVATIONS", "VEHICLES", "LEGACY_DEFAULTS"]

SPLITS = ("train", "test")
#: The observation layouts (``haco_jax.envs.observation``): ``v1`` (260-d: ego, navigation,
#: lidar), ``v2`` (v1 + the perception block; the default since December 19, 2026).
OBSERVATIONS = ("v1", "v2")
#: The ego vehicle versions (``haco_jax.envs.vehicles.EgoVehicle``): ``v1`` (no reverse), ``v2``
#: (an automatic gearbox with a low-speed reverse; the default since December 19, 2026).
VEHICLES = ("v1", "v2")
#: The allowed values of the choice fields (``haco --help`` prints them).
CHOICES: dict[str, dict[str, tuple]] = {
    "EnvConfig": {"split": SPLITS, "observation": OBSERVATIONS, "vehicle": VEHICLES}
}
#: The values of the versioned fields for settings written before the field existed (a
#: ``config.json`` or a policy file of an earlier run): those ran the benchmark's first version.
#: :meth:`EnvConfig.from_dict` fills them in where a stored dict lacks the field.
LEGACY_DEFAULTS: dict[str, object] = {"observation": "v1", "vehicle": "v1"}


@dataclass(frozen=True)
class EnvConfig:
    # ----- scenes / splits -------------------------------------------------------------------
    split: str = "train"
    """``"train"`` or ``"test"``: which 50-scene set ``reset`` draws from."""
    scene_seeds: Optional[tuple[int, ...]] = None
    """Explicit scene seeds; overrides ``split``/``num_scenes_per_split`` when given."""
    num_scenes_per_split: int = 50
    """Scenes per split (the paper: 50 train, 50 test). Allowed 1..10000."""
    train_seed_start: int = 0
    """Train scene seeds are ``train_seed_start + [0, num_scenes_per_split)``."""
    test_seed_start: int = 100_000
    """Test scene seeds are ``test_seed_start + [0, num_scenes_per_split)`` (disjoint from train)."""

    # ----- road geometry (drawn per scene) ---------------------------------------------------
    num_blocks_range: tuple[int, int] = (3, 5)
    """Number of blocks after the initial straight (straight, curve L/R, S-bend; an S-bend counts
    once). 1..12."""
    lanes_range: tuple[int, int] = (2, 4)
    """Lane count range; within the range, 3 lanes is weighted x3 ("mostly 3", as in the paper)."""
    lane_width_range: tuple[float, float] = (3.5, 4.0)
    """Lane width [m], uniform per scene. Allowed within [2.5, 5]."""
    curve_radius_range: tuple[float, float] = (40.0, 120.0)
    """Curve radius of the road centre line [m]. Allowed within [20, 1000]."""
    curve_angle_range: tuple[float, float] = (30.0, 90.0)
    """Curve angle [deg] of single curves (S-bends use 0.6x per half). Allowed within [5, 120]."""
    straight_length_range: tuple[float, float] = (40.0, 100.0)
    """Length of straight blocks [m]. Allowed within [10, 1000]."""
    start_straight_length: float = 50.0
    """Length of the first (spawn) straight [m]. Allowed 20..500."""

    # ----- traffic and obstacles -------------------------------------------------------------
    traffic_density: float = 0.2
    """Probability that each 25-m slot of each lane holds an IDM/MOBIL vehicle. Allowed [0, 1]."""
    traffic_speed_range: tuple[float, float] = (9.0, 14.0)
    """Traffic target (and initial) speed [m/s]. Allowed within [0, max_speed]."""
    obstacle_probability: float = 0.3
    """Per-block probability (blocks after the first) of a static obstacle (broken-down car or a
    row of cones) on one lane. Allowed [0, 1]."""
    randomize_traffic: bool = False
    """If True, traffic placement is re-drawn every episode (from the reset RNG) instead of being
    fixed by the scene seed."""

    # ----- ego / timing ----------------------------------------------------------------------
    horizon: int = 1000
    """Policy steps before truncation. Allowed >= 1."""
    policy_frequency: int = 10
    """Policy (decision) rate [Hz]; 10 Hz = 0.1 s a step, as in the paper. Allowed 1..100."""
    simulation_frequency: int = 10
    """Physics rate [Hz]; must be a multiple of ``policy_frequency``. 10 Hz (one physics step per
    decision) is stable for these speeds and steering limits; raise it for finer physics."""
    spawn_lane_index: Optional[int] = None
    """Ego spawn lane (0 = leftmost, clipped to the lane count); None = drawn from the scene seed."""
    initial_speed: float = 8.0
    """Ego initial speed [m/s]. Allowed [0, max_speed]."""
    ego_target_speed: float = 16.0
    """Desired speed attribute given to the ego (used by traffic MOBIL predictions and the expert)."""
    max_speed: float = 25.0
    """Ego max speed [m/s]; also the lanes' speed limit and the speed normaliser. Allowed (0, 40]."""
    max_accel: float = 5.0
    """accel [m/s^2] = action[0] * max_accel. Allowed (0, 20]."""
    vehicle: str = "v2"
    """The ego vehicle (``haco_jax/envs/vehicles.py``): ``"v2"`` (default) has an automatic
    gearbox with a low-speed reverse (1 s of brake, action[0] <= -0.5, at standstill engages it;
    up to 3 m/s backwards; a positive action[0] at standstill shifts back), so a car stopped
    against an object can back out; ``"v1"`` (the first benchmark) cannot reverse."""
    max_steer: float = 0.35
    """steering [rad] = action[1] * max_steer (front-wheel angle; > 0 steers to the right, i.e.
    towards higher lane indices). Allowed (0, pi/3]."""

    # ----- episode logic ---------------------------------------------------------------------
    crash_terminates: bool = False
    """False (default, the paper's MetaDrive protocol): a collision with a vehicle or an object
    costs 1 once per contact event (a step with a new contact costs 1.0; the ego stops, the
    episode goes on; see ``safe_driving.py``), arrival after a collision still counts, only road
    departure ends the episode. True (the strict protocol): any collision ends the episode,
    costs 1, and is never an arrival."""
    out_of_road_terminates: bool = True
    """Road departure ends the episode."""
    out_of_road_margin: float = 0.0
    """The ego is out of the road when its centre is more than half the road width +
    this margin [m] from the road centre line. Allowed [-1, 3]."""
    arrival_distance: float = 5.0
    """Arrival when the ego is within this many metres (along the route) of the end. Allowed
    [0.5, 50]."""
    speed_reward: float = 0.1
    """Per-step reward weight of speed / max_speed."""
    arrival_reward: float = 10.0
    """Bonus on arrival."""
    crash_penalty: float = 5.0
    """Penalty (subtracted) on a step that costs: a new contact event (strict protocol: a
    collision) or road departure."""

    # ----- observation -----------------------------------------------------------------------
    lidar_beams: int = 240
    """Number of lidar beams over 360 deg (the paper: 240). Allowed 4..1024."""
    lidar_range: float = 50.0
    """Lidar range [m]. Allowed (0, 200]."""
    observation: str = "v2"
    """The observation layout (``haco_jax/envs/observation.py``): ``"v2"`` (default, 292-d with
    240 beams: v1 + the nearest object ahead and behind in the ego's and each neighbour lane, with
    its gap, relative speed and static flag, the ego's lane index and the lane count) or ``"v1"``
    (the first benchmark's 260-d ego / navigation / lidar layout)."""
    perception_range: float = 80.0
    """Range [m] of bumper gap within which observation v2's perception block reports objects.
    Allowed (0, 200]."""

    # ----- rendering -------------------------------------------------------------------------
    screen_width: int = 800
    """Width [px] of the rendered view. Allowed 64..4096."""
    screen_height: int = 600
    """Height [px] of the rendered view. Allowed 64..4096."""
    scaling: float = 5.5
    """Pixels per metre of the rendered view."""

    def __post_init__(self) -> None:
        validate_env_config(self)

    # -------------------------------------------------------------------------------------
    @property
    def seeds(self) -> tuple[int, ...]:
        """The scene seeds ``reset`` draws from (``scene_seeds`` or the split's range)."""
        if self.scene_seeds is not None:
            return tuple(self.scene_seeds)
        start = self.train_seed_start if self.split == "train" else self.test_seed_start
        return tuple(range(start, start + self.num_scenes_per_split))

    def replace(self, **overrides) -> "EnvConfig":
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, drop_unknown: bool = False) -> "EnvConfig":
        """The config of a stored dict (``config.json``'s ``env``, a policy file's ``meta["env"]``):
        the versioned fields it lacks take their :data:`LEGACY_DEFAULTS` (the dict predates them);
        unknown fields raise ``ValueError``, or are dropped with ``drop_unknown``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown and not drop_unknown:
            raise ValueError(f"unknown env config fields {unknown}")
        values = {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in data}}
        values.update({k: v for k, v in data.items() if k in names})
        return cls(**values)
