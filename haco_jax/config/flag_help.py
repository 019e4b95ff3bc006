"""Help lines of the ``--section.field`` flags, taken from the config dataclasses' docstrings.

:func:`field_descriptions` reads a config class's Google-style docstring entries (``name:
text``, ``a, b: text``, ``a / b: text``, continued on more-indented lines, in any section such
as ``Attributes:``) and the string literals that follow field declarations;
:func:`field_help` makes the one-line help of a flag (first sentence, plain text, default) and
:func:`flag_metavar` its metavar (the allowed values of a choice field, ``{a,b}``).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import re
import textwrap
from typing import Any, Optional

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :class:`x.Y` -> Y (the last dotted part)
_LITERAL = re.compile(r"``([^`]+)``")
_STRONG = re.compile(r"\*\*(\S(?:[^*]*\S)?)\*\*")
_EMPHASIS = re.compile(r"(?<![\w*])\*(\S(?:[^*]*\S)?)\*(?![\w*])")
_ENTRY = re.compile(r"^(\s+)([A-Za-z_]\w*(?:\s*[,/]\s*[A-Za-z_]\w*)*)\s*:\s+(\S.*)$")


def plain_text(text: str) -> str:
    """``text`` with reST markup rendered as plain text: ````x```` -> ``x``, ``:class:`a.B``` ->
    ``B``, ``**x**`` / ``*x*`` -> ``x``."""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = _LITERAL.sub(r"\1", text)
    return _EMPHASIS.sub(r"\1", _STRONG.sub(r"\1", text))


#: Words whose final dot ends no sentence (matched case-insensitively after a space or bracket).
ABBREVIATIONS = tuple(p + w for w in ("e.g.", "i.e.", "vs.", "cf.") for p in " ([")


def first_sentence(text: str) -> str:
    """The first sentence of ``text``: up to the first ``.``, ``!`` or ``?`` that is outside
    brackets and followed by a space and a capital letter, a digit, a bracket or a quote, and that
    does not end an abbreviation of :data:`ABBREVIATIONS` (so ``e.g. SAC``, ``2.0`` and ``(... ).
    Then`` are handled)."""
    text = " ".join(text.split())
    depth = 0
    for i, ch in enumerate(text):
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth = max(depth - 1, 0)
        elif (
            ch in ".!?"
            and depth == 0
            and text[i + 1 : i + 2] == " "
            and i + 2 < len(text)
            and (text[i + 2].isupper() or text[i + 2].isdigit() or text[i + 2] in "(`'\"*")
            and not (" " + text[: i + 1]).lower().endswith(ABBREVIATIONS)
        ):
            return text[: i + 1]
    return text


def _docstring_entries(doc: str, names: set) -> dict[str, str]:
    """``{field: description}`` from the Google-style entries (``name: text``, ``a, b: text`` or
    ``a / b: text``, continued on more-indented lines) of any section of ``doc`` whose names are
    all in ``names``."""
    out: dict[str, str] = {}
    current: Optional[tuple[list, int, list]] = None

    def flush():
        if current is not None:
            for name in current[0]:
                out.setdefault(name, " ".join(current[2]))

    for line in inspect.cleandoc(doc).splitlines():
        indent = len(line) - len(line.lstrip())
        m = _ENTRY.match(line)
        fields = [n.strip() for n in re.split(r"[,/]", m.group(2))] if m else []
        if m and all(f in names for f in fields):
            flush()
            current = (fields, indent, [m.group(3).strip()])
        elif current is not None and line.strip() and indent > current[1]:
            current[2].append(line.strip())
        else:
            flush()
            current = None
    flush()
    return out


def _attribute_docstrings(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of the string literals that follow field declarations in the body
    of ``cls`` (the style of :class:`~haco_jax.config.env.EnvConfig`)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out = {}
    for node, after in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            out[node.target.id] = after.value.value
    return out


@functools.lru_cache(maxsize=None)
def field_descriptions(cls: type) -> dict[str, str]:
    """``{field: one-line description}`` of config dataclass ``cls``: the first sentence of its
    docstring entry (class docstring sections such as ``Attributes:``, or a string literal after
    the field), as plain text. Fields without one are missing from the dict."""
    names = {f.name for f in dataclasses.fields(cls)}
    docs = _attribute_docstrings(cls)
    for klass in cls.__mro__:  # a field documented by a base class counts too
        for name, text in _docstring_entries(klass.__doc__ or "", names).items():
            docs.setdefault(name, text)
    out = {}
    for name, text in docs.items():
        line = first_sentence(plain_text(text))
        if line:
            out[name] = line[0].upper() + line[1:]
    return out


def _flag_text(value: Any) -> str:
    """``value`` as it is written on the command line."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(_flag_text(v) for v in value)
    return str(value)


def field_help(cls: type, f: dataclasses.Field, show_default: bool = True) -> str:
    """The help line of the flag of field ``f`` of ``cls``: its description and (``show_default``)
    its default. (The allowed values of a choice field are the flag's metavar, ``{a,b}``.)"""
    text = field_descriptions(cls).get(f.name, "")
    if show_default:
        default = f.default if f.default is not dataclasses.MISSING else None
        text = f"{text} (default: {_flag_text(default)})".strip()
    return text.replace("%", "%%")


def flag_metavar(cls: type, f: dataclasses.Field) -> str:
    from haco_jax.config.validation import field_choices

    choices = field_choices(cls).get(f.name)
    if choices:
        return "{" + ",".join(map(str, choices)) + "}"
    return _type_metavar(str(f.type).replace("typing.", "").replace(" ", ""))


def _type_metavar(t: str) -> str:
    """``Optional[float]`` -> ``FLOAT|none``, ``tuple[int,...]`` -> ``INT,...``, ``bool`` ->
    ``{true,false}``."""
    if t.startswith("Optional[") and t.endswith("]"):
        return _type_metavar(t[len("Optional[") : -1]) + "|none"
    if t.endswith("|None"):
        return _type_metavar(t[: -len("|None")]) + "|none"
    if t.startswith("tuple[") and t.endswith("]"):
        return ",".join("..." if p == "..." else _type_metavar(p) for p in t[len("tuple[") : -1].split(","))
    return {"bool": "{true,false}", "str": "TEXT"}.get(t, t.upper())
