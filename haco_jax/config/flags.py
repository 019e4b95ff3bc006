"""One flag builder for every command: a ``--<section>.<field>`` flag per config field.

:func:`add_config_flags` adds the flags of config dataclasses to a parser (help lines from the
docstrings, :mod:`haco_jax.config.flag_help`); :func:`parse_flag_value` parses one value (tuples as
comma-separated values, booleans ``true/false``, optional fields ``none``);
:func:`config_from_args` applies the given flags to an
:class:`~haco_jax.config.ExperimentConfig` (and :func:`config_from_flags` to one section). A bad
flag or value is a :class:`CLIError`: one line, exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any, Mapping, Optional

from haco_jax.config import experiment
from haco_jax.config.flag_help import field_help, flag_metavar

#: Every config section, in flag order (from :data:`haco_jax.config.experiment.METHODS`).
SECTIONS = tuple(experiment.ExperimentConfig.section_classes())
#: The ``--method`` choices (:data:`haco_jax.config.experiment.METHODS`).
METHODS = tuple(experiment.METHODS)
#: ``--method``'s help groups (:attr:`~haco_jax.config.experiment.Method.family`).
FAMILIES = {"human": "with the simulated human", "alone": "without a human (gate none, its default)",
            "offline": "offline on demos"}  # fmt: skip


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors raise :class:`CLIError` (one line, no usage dump)."""

    def error(self, message):
        raise CLIError(message)


def section_classes():
    """``{section: config class}`` (:meth:`haco_jax.config.ExperimentConfig.section_classes`)."""
    return experiment.ExperimentConfig.section_classes()


def parse_flag_value(text: str, type_name: str, default: Any, flag: str):
    """The value of flag ``flag`` given as ``text``, for a field of type ``type_name`` (its
    annotation string) whose current value is ``default``: ``true/false`` for bools,
    comma-separated tuples, ``none`` for optional fields; :class:`CLIError` if it does not
    parse."""
    t = type_name.replace("typing.", "").replace(" ", "")
    optional = t.startswith("Optional[") or t.endswith("|None") or t.startswith("None|")
    if optional and text.lower() in ("none", "null", ""):
        return None
    base = t[len("Optional[") : -1] if t.startswith("Optional[") else t.replace("|None", "").replace("None|", "")
    if isinstance(default, bool) or base == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise CLIError(f"{flag}: expected true/false, got {text!r}")
    if base.startswith("tuple") or isinstance(default, tuple):
        inner = (
            base[len("tuple[") :].split(",")[0].rstrip("]")
            if base.startswith("tuple[")
            else (type(default[0]).__name__ if default else "float")
        )
        parts = [p for p in text.split(",") if p.strip() != ""]
        return tuple(parse_flag_value(p.strip(), inner, None, flag) for p in parts)
    try:
        if base == "int" or isinstance(default, int):
            return int(text)
        if base == "float" or isinstance(default, float):
            return float(text)
    except ValueError:
        raise CLIError(f"{flag}: expected a {base}, got {text!r}") from None
    return text


def add_config_flags(
    parser: argparse.ArgumentParser,
    sections: Optional[Mapping[str, type]] = None,
    show_defaults: bool = True,
    titles: Optional[Mapping[str, str]] = None,
) -> None:
    """One ``--<section>.<field>`` flag per field of each config class in ``sections``
    (``{section: dataclass}``; default: ``haco``, ``env``, ``gate``, ``run``), in one argument
    group per section (title ``titles[section]`` if given). Each flag's help is the field's
    description (:func:`field_descriptions`), its allowed values and (``show_defaults``) its
    default; a flag not given stays ``None`` (keep the config's value)."""
    sections = section_classes() if sections is None else sections
    for section, cls in sections.items():
        title = (titles or {}).get(section, f"{section} config ({cls.__name__})")
        group = parser.add_argument_group(title)
        for f in dataclasses.fields(cls):
            group.add_argument(
                f"--{section}.{f.name}",
                dest=f"{section}.{f.name}",
                default=None,
                metavar=flag_metavar(cls, f),
                help=field_help(cls, f, show_defaults),
            )


def add_method_flag(parser: argparse.ArgumentParser) -> None:
    """``haco train``'s ``--method`` flag (default ``None``: HACO, or a resumed run's method)."""
    parser.add_argument("--method", choices=METHODS, default=None, help=method_help())


def method_help() -> str:
    """``--method``'s help, from the rows of :data:`~haco_jax.config.experiment.METHODS`."""
    groups = {family: [] for family in FAMILIES}
    for row in experiment.METHODS.values():
        if row.help:  # (empty: another row's words name it)
            groups[row.family].append(row.help)
    parts = [f"{FAMILIES[f]}: {', '.join(words)}" for f, words in groups.items() if words]
    return "the learner; " + "; ".join(parts) + ". Each method's settings are the flags of its section (--sac.*, ...)"


def train_flag_parser(prog: str = "haco train") -> Parser:
    """A parser of ``haco train``'s learning flags (``--method`` and every ``--<section>.<field>``),
    without the command line's own (``--resume``, ``--debug``): the sweep checks its trials with it."""
    parser = Parser(prog=prog)
    add_method_flag(parser)
    add_config_flags(parser)
    return parser


def section_changes(args: argparse.Namespace, section: str, cls: type, base: Any = None) -> dict:
    """``{field: value}`` of the ``--<section>.<field>`` flags given in ``args`` (parsed against
    the values of ``base``, an instance of ``cls``, or the class defaults)."""
    changes = {}
    for f in dataclasses.fields(cls):
        text = getattr(args, f"{section}.{f.name}", None)
        if text is None:
            continue
        current = (
            getattr(base, f.name) if base is not None else (f.default if f.default is not dataclasses.MISSING else None)
        )
        changes[f.name] = parse_flag_value(text, str(f.type), current, f"--{section}.{f.name}")
    return changes


def config_from_flags(args: argparse.Namespace, section: str, cls: type, base: Any = None):
    """An instance of ``cls``: ``base`` (default ``cls()``) with the ``--<section>.<field>`` flags
    of ``args`` applied; :class:`CLIError` (one line) if a value is invalid."""
    changes = section_changes(args, section, cls, base)
    try:
        return dataclasses.replace(base, **changes) if base is not None else cls(**changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def config_from_args(args: argparse.Namespace, base=None):
    """Apply the ``--section.field`` flags given on the command line to ``base`` (or defaults)."""
    ExperimentConfig = experiment.ExperimentConfig
    method = getattr(args, "method", None)
    try:
        if base is None:
            base = ExperimentConfig.for_method(method or "haco")
        elif method is not None and method != base.method:
            raise CLIError(
                f"this run was trained with --method {base.method}; it cannot continue as {method}: "
                "resume without --method, or start a new run folder (--run.name NEW)"
            )
    except ValueError as err:
        raise CLIError(str(err)) from None
    classes = section_classes()
    changes = {s: section_changes(args, s, cls, getattr(base, s)) for s, cls in classes.items()}
    try:
        sections = {s: dataclasses.replace(getattr(base, s), **changes[s]) for s in classes}
        return dataclasses.replace(base, **sections)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None
