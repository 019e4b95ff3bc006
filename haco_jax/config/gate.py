"""`GateConfig`: the single source of truth for every human-gate knob.

`haco_jax.config` re-exports this class. All fields are plain Python values so the config can be
written to / read from ``config.json``.

Simulated-human knobs that depend on the intervention *style* default to ``None`` and are filled
from :data:`STYLE_PRESETS` by :meth:`GateConfig.resolved` -- the one place where presets become
effective values. Setting such a field explicitly overrides the preset.

Units: ``*_steps`` fields count policy steps (0.1 s each at the benchmark's 10 Hz); actions are
``[acceleration, steering]`` in ``[-1, 1]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from haco_jax.config.presets import BEHAVIOUR_STYLE_PRESETS, PERSON_STYLE_PRESETS, PRESETS_BY_JUDGE, STYLE_PRESETS
from haco_jax.config.validation import check_choice, check_int, check_range, invalid

GATE_KINDS = ("simulated", "keyboard", "joystick", "none")
STYLES = ("frequent-short", "rare-long")
#: How the simulated human judges the agent: ``"person"`` (default since December 19, 2026) takes
#: over where a person would: not for another safe line, seconds before a stopped object, and it
#: gets a car stuck against an object out (``haco_jax.human.person``); ``"behaviour"`` (the default
#: before) watches the car -- its executed controls over the last second, its forecast motion, its
#: speed -- and steps in when it strays from the expert's own line (``haco_jax.human.behaviour``);
#: ``"proposal"`` judges each single sampled proposal (the first simulated human,
#: ``haco_jax.human.simulated``; kept for comparison).
JUDGES = ("person", "behaviour", "proposal")
#: The values of the versioned fields for a stored gate config that lacks them (written before the
#: field existed): :meth:`GateConfig.from_dict` fills them in.
LEGACY_DEFAULTS: dict[str, Any] = {"judge": "behaviour"}
#: The allowed values of the choice fields (``haco --help`` prints them).
CHOICES: dict[str, dict[str, tuple]] = {"GateConfig": {"kind": GATE_KINDS, "judge": JUDGES, "style": STYLES}}


@dataclass(frozen=True)
class GateConfig:
    """Knobs of the human gate (which gate, cost function, simulated-human behaviour, devices).

    General:
        kind: ``"simulated"`` (rule-based expert + intervention policy), ``"keyboard"`` or
            ``"joystick"`` (a real person through pygame), or ``"none"`` (no human: the agent
            drives alone, ``NullGate``).
        seed: seed of the simulated human's ``np.random.default_rng`` (noise, misses).

    Simulated human -- judge, style and thresholds (``None`` = take the value of the preset of
    ``style`` for ``judge``: :data:`BEHAVIOUR_STYLE_PRESETS` or :data:`STYLE_PRESETS`):
        judge: ``"person"`` (default; takes over where a person would) | ``"behaviour"`` (watches
            the car, enforces the expert's line) | ``"proposal"`` (the first simulated human:
            judges each single sampled proposal). See :data:`JUDGES`.
        style: ``"frequent-short"`` | ``"rare-long"``.
        deviation_threshold: takeover when the weighted distance between agent and expert action
            (see ``steer_weight`` / ``accel_weight``) exceeds this -- for the behaviour judge its
            RMS over the last ``judge_window_steps`` agent-driven steps. Range (0, inf).
        deviation_patience_steps: takeover once the deviation has exceeded
            ``deviation_threshold`` for this many consecutive steps (>= 1).
        release_threshold: the agent "agrees" when its weighted distance is <= this (>= 0); for
            the behaviour judge the RMS over the last ``release_agreement_steps`` proposals.
        min_takeover_steps: a takeover lasts at least this many steps (>= 1).
        release_agreement_steps: after the minimum hold, release once the agent has agreed (and its
            action is forecast safe) for this many consecutive steps (>= 1).
        forecast_horizon_steps: horizon of the safety forecast of the agent's action (>= 1).
        steer_weight, accel_weight: weights of the steering / acceleration difference in the
            deviation ``sqrt((accel_weight*da)^2 + (steer_weight*ds)^2)`` (>= 0, not both 0).

    Simulated human -- behaviour judge only (``haco_jax/human/behaviour.py``):
        judge_window_steps: the window [steps] over which the car's driving is judged (>= 1).
        motion_smoothing_steps: the car's current motion is the EMA of its executed controls with
            span this many steps (``lambda = 2 / (span + 1)``); the danger forecast holds it (>= 1).
        slow_speed_fraction: "too slow" below this fraction of the expert's target speed while
            the expert would accelerate and the car does not, in [0, 1]. (At 0.5 HACO agents
            learned to cruise at 8-9 m/s, just above it, where the expert drives 16.)
        slow_patience_steps: takeover once the car has been "too slow" for this many
            consecutive steps (>= 1).
        heading_limit_rad: "pointing off the road" when the heading error to the road exceeds
            this [rad], for ``heading_patience_steps`` consecutive steps (>= 1).
        heading_patience_steps: takeover once the car has pointed off the road for this many
            consecutive steps (>= 1).
        lane_offset_fraction: "straddling a lane line" when the car's centre is more than this
            fraction of the lane width from its lane's centre (0, 0.5], for
            ``lane_patience_steps`` consecutive steps.
        lane_patience_steps: takeover once the car has straddled a lane line for this many
            consecutive steps (>= 1; a lane change crosses in < 1 s); ``None`` = the preset's
            (15 for the behaviour judge, 30 for the person judge).
        reaction_delay_jitter_steps: the reaction delay of each trigger is drawn uniformly from
            ``reaction_delay_steps .. reaction_delay_steps + jitter`` (>= 0).

    Simulated human -- person judge only (``haco_jax/human/person.py``):
        hazard_lead_s: a static or stopped object ahead in the car's path is a hazard when the car
            would reach it within this many seconds at its speed (> 0) ...
        hazard_decel: ... and stopping short of it (keeping 4 m) would need more than this
            deceleration [m/s^2] than the car is braking with (> 0).
        stuck_patience_steps: takeover once the car has stood against an object in its path
            (< 0.5 m/s, within 1.5 m) for this many consecutive steps (>= 1); the expert backs it
            out (vehicle v2).

    Simulated human -- imperfection (all seeded by ``seed``):
        reaction_delay_steps: a takeover decision is acted on this many steps later (>= 0), for
            every trigger except danger that is imminent (a reflex; see ``simulated.py``).
        urgent_horizon_steps: danger forecast within this many steps (>= 0; 0 = never) is
            imminent: it is acted on at once, bypassing the reaction delay (a reflex).
        action_noise_std: std of Gaussian noise added to the expert action; result clipped to
            [-1, 1] (>= 0).
        miss_probability: probability, each step, that a needed *deviation* takeover is not noticed;
            forecast danger is never missed. In [0, 1].
        expert_perception_m: the expert driver's range [m]: it ignores vehicles and obstacles
            whose bumper gap to the ego exceeds this (e.g. 50, the agent's lidar range), so its lane
            changes and braking answer only what the agent can sense. ``None`` (default): it sees
            every object in a lane at any range. > 0.

    Keyboard (per policy step):
        kb_steer_increment: steering change per step while A/D (left/right) is held, in (0, 1].
        kb_steer_decay: steering magnitude removed per step when no steering key is held, [0, 1].
        kb_throttle: acceleration command while W/Up is held, in [0, 1].
        kb_brake: acceleration command while S/Down is held, in [-1, 0].
        kb_invert_steer: flip the steering sign (default: left key -> negative steering, which is a
            left turn in highway-env's screen frame; set if the env uses the opposite convention).

    Joystick / wheel (axis / button indices of pygame's joystick API; -1 = not used):
        joy_device_index: which joystick to open (>= 0).
        joy_steer_axis: steering axis (>= 0).
        joy_throttle_axis: throttle axis (>= 0). With ``joy_brake_axis == -1`` this axis is
            bipolar (positive = accelerate, negative = brake, after inversion; e.g. a gamepad stick).
        joy_brake_axis: brake axis or -1.
        joy_invert_steer / joy_invert_throttle / joy_invert_brake: negate the raw axis value.
            (``joy_invert_throttle`` defaults to True: a gamepad stick pushed up reads -1.)
        joy_pedals_rest_at_minus_one: pedal axes rest at -1 and read +1 fully pressed; they are
            mapped to [0, 1] before the dead-zone (typical for wheels / triggers).
        joy_dead_zone: deflection below this is ignored; beyond it the axis takes over, in [0, 1).
        joy_takeover_button: button that takes over while held (a paddle), or -1.
        joy_pause_button: button that toggles pause, or -1.
    """

    kind: str = "simulated"
    seed: int = 0

    # simulated human: judge, style + preset-resolved thresholds
    judge: str = "person"
    style: str = "frequent-short"
    deviation_threshold: Optional[float] = None
    deviation_patience_steps: Optional[int] = None
    release_threshold: Optional[float] = None
    min_takeover_steps: Optional[int] = None
    release_agreement_steps: Optional[int] = None
    forecast_horizon_steps: Optional[int] = None
    steer_weight: float = 2.0
    accel_weight: float = 0.5

    # simulated human: behaviour judge
    judge_window_steps: int = 10
    motion_smoothing_steps: int = 3
    slow_speed_fraction: float = 0.75
    slow_patience_steps: Optional[int] = None
    heading_limit_rad: float = 0.35
    heading_patience_steps: Optional[int] = None
    lane_offset_fraction: float = 0.3
    lane_patience_steps: Optional[int] = None
    reaction_delay_jitter_steps: int = 1

    # simulated human: person judge
    hazard_lead_s: float = 3.0
    hazard_decel: float = 2.0
    stuck_patience_steps: int = 10

    # simulated human: imperfection
    reaction_delay_steps: int = 2
    urgent_horizon_steps: int = 5
    action_noise_std: float = 0.05
    miss_probability: float = 0.0
    expert_perception_m: Optional[float] = None

    # keyboard
    kb_steer_increment: float = 0.15
    kb_steer_decay: float = 0.25
    kb_throttle: float = 0.8
    kb_brake: float = -1.0
    kb_invert_steer: bool = False

    # joystick / wheel
    joy_device_index: int = 0
    joy_steer_axis: int = 0
    joy_throttle_axis: int = 1
    joy_brake_axis: int = -1
    joy_invert_steer: bool = False
    joy_invert_throttle: bool = True
    joy_invert_brake: bool = False
    joy_pedals_rest_at_minus_one: bool = False
    joy_dead_zone: float = 0.1
    joy_takeover_button: int = 0
    joy_pause_button: int = -1

    def __post_init__(self) -> None:
        validate_gate_config(self)

    # ------------------------------------------------------------------ presets
    def resolved(self) -> "GateConfig":
        """Return a copy whose ``None`` preset fields hold the values of ``self.style``'s preset
        for ``self.judge``.

        Explicitly set fields are kept. This is the only place where presets take effect.
        """
        preset = PRESETS_BY_JUDGE[self.judge][self.style]
        fill = {k: v for k, v in preset.items() if getattr(self, k) is None}
        return dataclasses.replace(self, **fill) if fill else self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GateConfig":
        """Build from a mapping, rejecting unknown keys (with their names)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"GateConfig: unknown field(s) {unknown}")
        return cls(**{**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in d}, **dict(d)})


__all__ = [
    "GateConfig",
    "STYLE_PRESETS",
    "BEHAVIOUR_STYLE_PRESETS",
    "PERSON_STYLE_PRESETS",
    "PRESETS_BY_JUDGE",
    "LEGACY_DEFAULTS",
    "GATE_KINDS",
    "STYLES",
    "JUDGES",
]


def validate_gate_config(cfg: "GateConfig") -> None:
    """Check (and normalise) every field of a :class:`GateConfig`; one-line ``ValueError`` on a bad value."""
    check_choice(cfg, "kind", GATE_KINDS)
    check_choice(cfg, "style", STYLES)
    check_choice(cfg, "judge", JUDGES)
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool):
        raise invalid(cfg, "seed", cfg.seed, "an int")

    inf = float("inf")
    check_range(cfg, "deviation_threshold", 0.0, inf, lo_open=True, optional=True)
    check_int(cfg, "deviation_patience_steps", 1, optional=True)
    check_range(cfg, "release_threshold", 0.0, inf, optional=True)
    check_int(cfg, "min_takeover_steps", 1, optional=True)
    check_int(cfg, "release_agreement_steps", 1, optional=True)
    check_int(cfg, "forecast_horizon_steps", 1, optional=True)
    check_range(cfg, "steer_weight", 0.0, inf)
    check_range(cfg, "accel_weight", 0.0, inf)
    if cfg.steer_weight == 0 and cfg.accel_weight == 0:
        raise invalid(cfg, "steer_weight", cfg.steer_weight, "steer_weight or accel_weight > 0")
    check_int(cfg, "judge_window_steps", 1)
    check_int(cfg, "motion_smoothing_steps", 1)
    check_range(cfg, "slow_speed_fraction", 0.0, 1.0)
    check_int(cfg, "slow_patience_steps", 1, optional=True)
    check_range(cfg, "heading_limit_rad", 0.0, 3.1416, lo_open=True)
    check_int(cfg, "heading_patience_steps", 1, optional=True)
    check_range(cfg, "lane_offset_fraction", 0.0, 0.5, lo_open=True)
    check_int(cfg, "lane_patience_steps", 1, optional=True)
    check_range(cfg, "hazard_lead_s", 0.0, inf, lo_open=True)
    check_range(cfg, "hazard_decel", 0.0, inf, lo_open=True)
    check_int(cfg, "stuck_patience_steps", 1)
    check_int(cfg, "reaction_delay_jitter_steps", 0)
    check_int(cfg, "reaction_delay_steps", 0)
    check_int(cfg, "urgent_horizon_steps", 0)
    check_range(cfg, "action_noise_std", 0.0, inf)
    check_range(cfg, "miss_probability", 0.0, 1.0)
    check_range(cfg, "expert_perception_m", 0.0, inf, lo_open=True, optional=True)

    check_range(cfg, "kb_steer_increment", 0.0, 1.0, lo_open=True)
    check_range(cfg, "kb_steer_decay", 0.0, 1.0)
    check_range(cfg, "kb_throttle", 0.0, 1.0)
    check_range(cfg, "kb_brake", -1.0, 0.0)

    check_int(cfg, "joy_device_index", 0)
    check_int(cfg, "joy_steer_axis", 0)
    check_int(cfg, "joy_throttle_axis", 0)
    check_int(cfg, "joy_brake_axis", -1)
    check_int(cfg, "joy_takeover_button", -1)
    check_int(cfg, "joy_pause_button", -1)
    check_range(cfg, "joy_dead_zone", 0.0, 1.0, hi_open=True)
    for b in (
        "kb_invert_steer",
        "joy_invert_steer",
        "joy_invert_throttle",
        "joy_invert_brake",
        "joy_pedals_rest_at_minus_one",
    ):
        if not isinstance(getattr(cfg, b), bool):
            raise invalid(cfg, b, getattr(cfg, b), "a bool")
