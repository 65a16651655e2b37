"""Checking ``{field: value}`` dicts against a dataclass's fields: the key a field, the value of its type.

The overrides given as ``KEY=VALUE`` strings (``--model-overrides``, ``--preprocess``, ``hypliloc bench
--override``) and as config-file tables become dicts that set fields of ``ModelConfig`` or ``PreprocessConfig``;
:func:`check_fields` refuses an unknown key (naming the nearest field) or a value of the wrong type (naming the
type wanted) before the dataclass is built. It imports nothing of hypliloc, so the configuration modules of the
training (``hypliloc.config``) and of the model (``hypliloc.model.config``) can both use it.
"""

from __future__ import annotations

import difflib
import types
import typing
from dataclasses import fields
from typing import Any

__all__ = ["check_fields"]

_SINGULAR = {int: "an int", float: "a number", bool: "True or False", str: "a string", dict: "a dict",
             type(None): "None"}
_PLURAL = {int: "ints", float: "numbers", bool: "booleans", str: "strings", dict: "dicts", type(None): "Nones"}


def _arms(tp) -> tuple | None:
    """The members of a union type (``int | None``, ``Optional[int]``), else None."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        return typing.get_args(tp)
    return None


def _describe(tp, plural: bool = False) -> str:
    """``tuple[int, ...] | None`` -> "a tuple of ints or None": the type a field wants, as an error states it."""
    arms = _arms(tp)
    if arms is not None:
        return " or ".join(_describe(a, plural) for a in arms)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _describe(args[0], plural=True)
        elif args and all(a == args[0] for a in args):
            inner = f"{len(args)} {_describe(args[0], plural=True)}"
        else:
            inner = ", ".join(_describe(a) for a in args)
        return f"tuples of {inner}" if plural else f"a tuple of {inner}"
    table = _PLURAL if plural else _SINGULAR
    return table.get(tp, getattr(tp, "__name__", str(tp)))


def _fits(value, tp) -> bool:
    """Whether ``value`` is of the field type ``tp`` (a list stands for a tuple, as JSON and TOML give them; an
    int is a number, a bool is not an int); a type this does not know accepts anything."""
    arms = _arms(tp)
    if arms is not None:
        return any(_fits(value, a) for a in arms)
    if tp is Any:
        return True
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp in (str, dict):
        return isinstance(value, tp)
    if typing.get_origin(tp) is tuple:
        if not isinstance(value, (tuple, list)):
            return False
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_fits(v, args[0]) for v in value)
        return len(value) == len(args) and all(_fits(v, a) for v, a in zip(value, args))
    return True


def check_fields(cls, values: dict, what: str) -> None:
    """Each key of ``values`` a field of the dataclass ``cls`` and each value of that field's type; else one
    ValueError naming ``what`` (the flag, the config table), the key and the nearest field, or the key, its value
    and the type the field wants. What the type does not say (ranges, which strings) is left to ``cls``."""
    hints = typing.get_type_hints(cls)
    known = [f.name for f in fields(cls)]
    for key, value in values.items():
        if key not in hints or key not in known:
            near = difflib.get_close_matches(key, sorted(known), n=1)
            hint = f"did you mean {near[0]}?" if near else f"known: {sorted(known)}"
            raise ValueError(f"{what}: unknown {cls.__name__} field {key!r}; {hint}")
        if not _fits(value, hints[key]):
            raise ValueError(f"{what}: {key} = {value!r}: expected {_describe(hints[key])}")
