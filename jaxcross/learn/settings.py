"""Nested configuration dataclasses as flat settings, without JAX: every leaf a ``Setting``
with a dotted path, its type, default and attribute docstring (``leaves``); values looked up
by path in nested mappings (``lookup``, ``paths``); the declared-type check of a value
(``type_wanted``) and how a value is typed on a command line (``shown``). What the settings
are is ``jaxcross.learn.config``'s."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
from collections.abc import Collection, Mapping
from typing import Any, NamedTuple


class Setting(NamedTuple):
    """One leaf of a nested configuration dataclass."""

    path: str  # "gamma", "base.iterations"
    type: str  # the annotation: "int", "float", "bool", "str" or "tuple[int, ...]"
    default: Any
    doc: str


def attribute_docs(cls) -> dict[str, str]:
    """Attribute docstrings of a dataclass and its bases (the string literal after a field)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__[:-1]):
        body = ast.parse(inspect.getsource(klass)).body[0].body
        for node, nxt in zip(body, body[1:], strict=False):
            if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(
                    nxt.value, ast.Constant):
                docs[node.target.id] = nxt.value.value
    return docs


def leaves(cls, prefix: str = "", defaults=None) -> dict[str, Setting]:
    """The leaves of a config dataclass, with the defaults of its fields (or of ``defaults``,
    the nested phase's default instance)."""
    docs, out = attribute_docs(cls), {}
    for f in dataclasses.fields(cls):
        value = f.default if defaults is None else getattr(defaults, f.name)
        if dataclasses.is_dataclass(value):
            out.update(leaves(type(value), prefix + f.name + ".", value))
        else:
            out[prefix + f.name] = Setting(prefix + f.name, f.type, value, docs.get(f.name, ""))
    return out


MISSING = object()  # what ``lookup`` gives for a path the data lacks


def lookup(data: Mapping, path: str):
    """The value at a dotted path of nested mappings, or MISSING."""
    for part in path.split("."):
        if not isinstance(data, Mapping) or part not in data:
            return MISSING
        data = data[part]
    return data


def paths(data: Mapping, nested: Collection[str], prefix: str = "") -> list[str]:
    """The dotted paths of nested mappings' leaves, descending only into the keys of
    ``nested`` (the configuration's own nested dataclasses)."""
    out = []
    for key, v in data.items():
        inner = isinstance(v, Mapping) and prefix + key in nested
        out += paths(v, nested, prefix + key + ".") if inner else [prefix + str(key)]
    return out


def type_wanted(kind: str, value) -> str | None:
    """None if ``value`` has the declared type ``kind`` ("int", "float", "bool", "str" or
    "tuple[int, ...]"; ints are accepted for floats, and a float must be finite), else what
    it should have been ("an integer", ...)."""
    if kind == "tuple[int, ...]":
        ok = isinstance(value, tuple) and all(_is_plain_int(v) for v in value)
    elif kind == "int":
        ok = _is_plain_int(value)
    elif kind == "float":
        ok = (_is_plain_int(value) or isinstance(value, float)) and math.isfinite(value)
    else:
        ok = isinstance(value, {"bool": bool, "str": str}[kind])
    return None if ok else _TYPE_NAMES[kind]


_TYPE_NAMES = {"int": "an integer", "float": "a finite number", "bool": "true or false",
               "str": "a string", "tuple[int, ...]": "a list of integers"}


def _is_plain_int(value) -> bool:
    """A Python int, not a bool: a setting must go into config.json as it is, and numpy
    integers do not (``jaxcross.spec.is_int`` accepts them where values are only read)."""
    return isinstance(value, int) and not isinstance(value, bool)


def shown(value) -> str:
    """A value as it is typed on the command line (hidden widths space-separated)."""
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "(none)"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)
