"""Human gates: protocol, intervention costs, simulated human, keyboard / joystick gates, HUD.

The pygame-based names (``KeyboardGate``, ``JoystickGate``, ``DrivingWindow``, ``HudState``) are
imported lazily so that ``import haco_jax.human`` does not import pygame; submodules such as
``haco_jax.human.expert`` import without side effects.
"""

from haco_jax.config.gate import GateConfig
from haco_jax.config.presets import BEHAVIOUR_STYLE_PRESETS, STYLE_PRESETS
from haco_jax.human.behaviour import BehaviourHuman  # noqa: E402  (subclass of the above)
from haco_jax.human.costs import constant_cost, cosine_cost, get_cost_fn
from haco_jax.human.gate import GateDecision, HumanGate
from haco_jax.human.person import PersonHuman
from haco_jax.human.scripted import NullGate, ScriptedGate
from haco_jax.human.simulated import SimulatedHuman, weighted_deviation

_LAZY = {
    "KeyboardGate": "haco_jax.human.keyboard",
    "JoystickGate": "haco_jax.human.joystick",
    "DrivingWindow": "haco_jax.human.display",
    "HudState": "haco_jax.human.display",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'haco_jax.human' has no attribute {name!r}")


#: The simulated human of each judge (``GateConfig.judge``).
SIMULATED_HUMANS = {"person": PersonHuman, "behaviour": BehaviourHuman, "proposal": SimulatedHuman}


def make_gate(config: GateConfig, **kwargs) -> HumanGate:
    """Build the gate named by ``config.kind`` (kwargs go to its constructor).

    ``kind="none"`` gives a :class:`NullGate` (the agent drives alone; ``cost_fn`` / ``seed``
    kwargs are accepted and ignored).
    """
    if config.kind == "none":
        return NullGate(config, **kwargs)
    if config.kind == "simulated":
        return SIMULATED_HUMANS[config.judge](config, **kwargs)
    if config.kind == "keyboard":
        from haco_jax.human.keyboard import KeyboardGate

        return KeyboardGate(config, **kwargs)
    if config.kind == "joystick":
        from haco_jax.human.joystick import JoystickGate

        return JoystickGate(config, **kwargs)
    raise ValueError(f"unknown gate kind {config.kind!r}")


__all__ = [
    "GateConfig",
    "STYLE_PRESETS",
    "BEHAVIOUR_STYLE_PRESETS",
    "BehaviourHuman",
    "PersonHuman",
    "SIMULATED_HUMANS",
    "GateDecision",
    "HumanGate",
    "NullGate",
    "ScriptedGate",
    "SimulatedHuman",
    "KeyboardGate",
    "JoystickGate",
    "DrivingWindow",
    "HudState",
    "cosine_cost",
    "constant_cost",
    "get_cost_fn",
    "weighted_deviation",
    "make_gate",
]
