"""The resolved settings of a command written as TOML: the ``config.toml`` that ``hypliloc train`` and
``hypliloc evaluate`` leave in their output directory, a file that ``--config`` (:mod:`hypliloc.configfile`) reads
back to give the run again.

:func:`dumps` covers what the settings hold: tables, strings, booleans, integers, floats, arrays, and ``None``.
TOML has no null, so a ``None`` value of a table is written as the inline table ``{ none = true }``
(:data:`NONE`), which :mod:`hypliloc.configfile` reads back as ``None``: a model override ``metric = None`` (the
ablation's "w/o M") must come back as None, not fall to the preset's default metric. A ``None`` inside an array or
an inline table has no such form and is refused. Strings use JSON's escapes (those of a TOML basic string), and a
key that is not bare (letters, digits, ``-``, ``_``) is quoted the same way.

It imports no command (:mod:`hypliloc.configfile`, which reads the files, imports them all), so the commands that
write a ``config.toml`` import this module and no circle forms.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from hypliloc import atomic

__all__ = ["NONE", "decode_none", "dumps", "write"]

#: How a ``None`` value of a table is spelled in TOML, which has no null.
NONE = {"none": True}


def dumps(tables: dict[str, dict]) -> str:
    """TOML text of ``{table name: {key: value}}``; nested dicts become sub-tables ``[name.key]``."""
    lines: list[str] = []

    def table(name: str, body: dict) -> None:
        lines.append(f"[{name}]")
        nested = []
        for key, value in body.items():
            if isinstance(value, dict):
                nested.append((key, value))
            elif value is None:
                lines.append(f"{_key(key)} = {{ none = true }}  # None (TOML has no null)")
            else:
                lines.append(f"{_key(key)} = {_value(value, f'{name}.{key}')}")
        lines.append("")
        for key, value in nested:
            table(f"{name}.{_key(key)}", value)

    for name, body in tables.items():
        table(name, body)
    return "\n".join(lines)


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else json.dumps(key)


def _value(value, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string uses JSON's escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v, where) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(v, where)}" for k, v in value.items()) + "}"
    if value is None:
        raise ValueError(f"{where}: TOML cannot hold None inside an array or inline table")
    raise ValueError(f"{where}: cannot write a {type(value).__name__} to TOML")


def decode_none(value):
    """The reader's side of :data:`NONE`: ``None`` for the inline table ``{ none = true }``, the values of any other
    table (dict) decoded alike, anything else as it is."""
    if value == NONE:
        return None
    if isinstance(value, dict):
        return {k: decode_none(v) for k, v in value.items()}
    return value


def write(path: str | os.PathLike, tables: dict[str, dict]) -> Path:
    """``path`` replaced whole (:func:`hypliloc.atomic.write_text`) by :func:`dumps` of ``tables``; a value TOML
    cannot hold is a ValueError naming it, raised before anything is written."""
    return atomic.write_text(path, dumps(tables))
