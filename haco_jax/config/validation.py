"""The validators of every config dataclass (:mod:`haco_jax.config`, :mod:`haco_jax.config.env`,
:mod:`haco_jax.config.gate`).

Each raises ``ValueError`` naming the class, the field and what is allowed. Two message forms
exist, one per family of configs, and are kept as they were (tests and users grep them):

* ``check_range`` / ``check_choice`` / ``check_int`` / :func:`invalid` (learner, run and gate
  configs): ``"HACOConfig.gamma=1.5 is invalid: expected a number in [0.0, 1.0)"``.
* :func:`require` / :func:`check_min_max` (``EnvConfig``): ``"EnvConfig.split must be 'train' or
  'test'; got 'val'"``.

The allowed values of a choice field are listed, next to its check, in the module-level
``CHOICES`` dict of the config's module (``{class name: {field: choices}}``); :func:`field_choices`
reads it (the CLI's help prints them).
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["check_range", "check_choice", "check_int", "invalid", "require", "check_min_max", "field_choices"]


def _owner(obj: Any) -> str:
    return obj if isinstance(obj, str) else type(obj).__name__


def invalid(obj: Any, name: str, value: Any, expected: str) -> ValueError:
    """``ValueError("<Class>.<name>=<value!r> is invalid: expected <expected>")``; ``obj`` is the
    config (or its class name)."""
    return ValueError(f"{_owner(obj)}.{name}={value!r} is invalid: expected {expected}")


def check_range(
    obj: Any, name: str, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False, optional: bool = False
) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``getattr(obj, name)`` is a number (not a bool,
    not NaN) in ``[lo, hi]`` (``(`` / ``)`` with ``lo_open`` / ``hi_open``); ``None`` passes when
    ``optional``. An infinite value passes only where a bound is infinite."""
    value = getattr(obj, name)
    if value is None and optional:
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok:  # NaN fails every comparison
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise invalid(obj, name, value, f"a number in {left}{lo}, {hi}{right}" + (" or None" if optional else ""))


def check_choice(obj: Any, name: str, choices: tuple) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``getattr(obj, name)`` is one of ``choices``."""
    value = getattr(obj, name)
    if value not in choices:
        raise invalid(obj, name, value, f"one of {choices}")


def check_int(obj: Any, name: str, lo: int, optional: bool = False) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``getattr(obj, name)`` is an int (not a bool)
    ``>= lo``; ``None`` passes when ``optional``."""
    value = getattr(obj, name)
    if value is None and optional:
        return
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise invalid(obj, name, value, f"an int >= {lo}" + (" or None" if optional else ""))


def require(cond: bool, obj: Any, name: str, allowed: str, value: Any) -> None:
    """Raise ``ValueError("<Class>.<name> must be <allowed>; got <value!r>")`` unless ``cond``."""
    if not cond:
        raise ValueError(f"{_owner(obj)}.{name} must be {allowed}; got {value!r}")


def check_min_max(obj: Any, name: str, value: Any, lo: float, hi: float) -> None:
    """:func:`require` that ``value`` is a ``(min, max)`` tuple of numbers with
    ``lo <= min <= max <= hi``."""
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        and lo <= value[0] <= value[1] <= hi
    )
    require(ok, obj, name, f"a (min, max) tuple with {lo} <= min <= max <= {hi}", value)


def field_choices(cls: type) -> dict[str, tuple]:
    """``{field: allowed values}`` of the choice fields of config class ``cls`` (from the
    ``CHOICES`` dict of its module; empty when it has none)."""
    module = sys.modules.get(cls.__module__)
    return dict(getattr(module, "CHOICES", {}).get(cls.__name__, {}))
