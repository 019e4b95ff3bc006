"""The simulated human's style presets: the values :meth:`GateConfig.resolved
<haco_jax.config.gate.GateConfig.resolved>` fills into the style fields left ``None``, per
judge (``PRESETS_BY_JUDGE``) and style (``frequent-short``, ``rare-long``)."""

from __future__ import annotations

from typing import Any

#: Style presets of the proposal-judging simulated human (paper ablation (a)). Keys are
#: GateConfig field names.
#:
#: * ``frequent-short`` (default): intervene as soon as the agent strays (one step over a moderate
#:   deviation), forecast danger 1 s ahead, hold briefly, hand back quickly -> dense, short takeovers.
#: * ``rare-long``: tolerate larger / longer deviations and look less far ahead (intervene later),
#:   then hold for 3 s and hand back only after a longer agreement -> sparse, long takeovers.
STYLE_PRESETS: dict[str, dict[str, Any]] = {
    "frequent-short": dict(
        deviation_threshold=0.6,
        deviation_patience_steps=1,
        release_threshold=0.5,
        min_takeover_steps=5,
        release_agreement_steps=2,
        forecast_horizon_steps=10,
    ),
    "rare-long": dict(
        deviation_threshold=1.0,
        deviation_patience_steps=3,
        release_threshold=0.6,
        min_takeover_steps=30,
        release_agreement_steps=3,
        forecast_horizon_steps=7,
    ),
}

#: Style presets of the behaviour-judging simulated human (the default judge). Here
#: ``deviation_threshold`` / ``release_threshold`` bound the RMS weighted deviation over a window
#: of steps (``judge_window_steps`` / ``release_agreement_steps``), not one step's deviation.
#:
#: The RMS threshold sits between the noise floor of HACO's exploration around the expert's action
#: (RMS ~0.45) and a random agent's (~1.2): it stops erratic driving, not a different but sound
#: line; pointing off the road, straddling a lane, danger and crawling have their own triggers.
#:
#: * ``frequent-short``: step in at RMS 1.0, a heading off the road for 0.3 s, crawling for 1 s,
#:   look 1 s ahead, hold 0.5 s, hand back after 0.3 s of agreement.
#: * ``rare-long``: tolerate RMS 1.3 for 0.3 s, a heading off the road for 0.6 s, crawling for
#:   2 s, look 0.7 s ahead, then hold 3 s and hand back after 0.5 s of agreement.
BEHAVIOUR_STYLE_PRESETS: dict[str, dict[str, Any]] = {
    "frequent-short": dict(
        deviation_threshold=1.0,
        deviation_patience_steps=1,
        release_threshold=0.75,
        min_takeover_steps=5,
        release_agreement_steps=3,
        forecast_horizon_steps=10,
        heading_patience_steps=3,
        slow_patience_steps=10,
        lane_patience_steps=15,
    ),
    "rare-long": dict(
        deviation_threshold=1.3,
        deviation_patience_steps=3,
        release_threshold=0.75,
        min_takeover_steps=30,
        release_agreement_steps=5,
        forecast_horizon_steps=7,
        heading_patience_steps=6,
        slow_patience_steps=20,
        lane_patience_steps=15,
    ),
}

#: Style presets of the person-like copilot (``haco_jax.human.person``, the default judge): the
#: behaviour judge's, with a lane line straddled for 3 s (not 1.5 s) before it steps in, and a
#: hand-back after 0.5 s (``frequent-short``) / 0.8 s (``rare-long``) of agreement: with several
#: sound lines to agree with, 0.3 s of agreement also comes by chance to an erratic car.
PERSON_STYLE_PRESETS: dict[str, dict[str, Any]] = {
    "frequent-short": {
        **BEHAVIOUR_STYLE_PRESETS["frequent-short"],
        "lane_patience_steps": 30,
        "release_agreement_steps": 5,
    },
    "rare-long": {**BEHAVIOUR_STYLE_PRESETS["rare-long"], "lane_patience_steps": 30, "release_agreement_steps": 8},
}

PRESETS_BY_JUDGE = {"person": PERSON_STYLE_PRESETS, "behaviour": BEHAVIOUR_STYLE_PRESETS, "proposal": STYLE_PRESETS}

PRESET_FIELDS = tuple(STYLE_PRESETS["frequent-short"].keys())
