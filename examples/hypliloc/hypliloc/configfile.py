"""``--config FILE``: command-line defaults from a TOML file, and the resolved settings written back as TOML.

TOML, read with the standard library's ``tomllib`` (``tomli``, its backport, on Python 3.10): no third-party parser
is needed to read it, and unlike YAML it has one way to write each value (no implicit typing of ``no`` / ``1e-3`` /
``08``). The file holds one table per subcommand, keyed by the flag names with ``-`` or ``_``::

    [train]
    preset = "tiny"
    data = "data/sim/hypliloc_cache/sim-52631161b7"
    epochs = 20
    lr = 0.001

    [train.model_overrides]       # the repeatable KEY=VALUE flags take a table
    sa_radii = [0.2, 0.4]

Every value becomes the flag's default, so a flag given on the command line overrides it (a repeatable
``KEY=VALUE`` flag adds to the table's entries, the command line's winning). An unknown key is an error naming it.
Writing (:func:`dumps`) covers what the settings hold: tables, strings, booleans, integers, floats, arrays; TOML
has no null, so a ``None`` is written as a comment and left to the default.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def load(path) -> dict:
    """The TOML file ``path`` as a dict; ValueError naming the file and the parser's message when it is not TOML."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a valid TOML file ({err})") from None


def _as_literal(value) -> str:
    """A value as the Python literal the KEY=VALUE flags parse (arrays become tuples)."""
    if isinstance(value, list):
        return repr(tuple(_plain(v) for v in value))
    return repr(_plain(value))


def _plain(value):
    if isinstance(value, list):
        return tuple(_plain(v) for v in value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def apply_defaults(parser: argparse.ArgumentParser, table: dict, path, command: str) -> None:
    """Set ``parser``'s defaults from ``table`` (the file's ``[command]`` table); unknown keys are an error."""
    actions = {a.dest: a for a in parser._actions if a.dest not in ("help", "config")}
    defaults, unknown = {}, []
    for key, value in table.items():
        dest = key.replace("-", "_")
        action = actions.get(dest)
        if action is None:
            unknown.append(key)
            continue
        if isinstance(action, argparse._AppendAction):  # KEY=VALUE flags: a table
            if not isinstance(value, dict):
                raise ValueError(f"{path}: [{command}] {key} must be a table of KEY = VALUE entries")
            value = [f"{k}={_as_literal(v)}" for k, v in value.items()]
        elif isinstance(value, dict):
            raise ValueError(f"{path}: [{command}] {key} is a table, but --{key.replace('_', '-')} takes one value")
        elif action.choices is not None and value not in action.choices:
            raise ValueError(f"{path}: [{command}] {key} = {value!r} is not one of {list(action.choices)}")
        elif isinstance(value, list):
            value = [_plain(v) for v in value]
        defaults[dest] = value
    if unknown:
        raise ValueError(f"{path}: [{command}] has unknown keys {unknown}; known: {sorted(actions)}")
    for dest, action in actions.items():
        if dest in defaults and action.required:
            action.required = False  # given by the file; the command line may still override it
    parser.set_defaults(**defaults)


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
                lines.append(f"# {key}: None (TOML has no null; left to the default)")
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


def write(path, tables: dict[str, dict]) -> Path:
    path = Path(path)
    path.write_text(dumps(tables))
    return path
