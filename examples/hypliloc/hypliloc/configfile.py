"""``--config FILE``: command-line defaults from a TOML file, checked against the command's flags.

It reads files; what the fields mean is in :mod:`hypliloc.config` and :mod:`hypliloc.model.config`, and the
resolved ``config.toml`` a run writes comes from :mod:`hypliloc.tomlwriter`.

TOML, read with the standard library's ``tomllib`` (``tomli``, its backport, on Python 3.10): no third-party parser
is needed to read it, and unlike YAML it has one way to write each value (no implicit typing of ``no`` / ``1e-3`` /
``08``). The file holds one table per subcommand, keyed by the flag names with ``-`` or ``_``::

    [train]
    preset = "tiny"
    data = "data/sim/hypliloc_cache/sim-1febee86b0-1695dc65"
    epochs = 20
    lr = 0.001

    [train.model_overrides]       # the repeatable KEY=VALUE flags take a table
    sa_radii = [0.2, 0.4]

Every value becomes the flag's default, so a flag given on the command line overrides it (a repeatable
``KEY=VALUE`` flag adds to the table's entries, the command line's winning). The file is checked as strictly as the
flags: a table that names no command (``[trian]``), a key outside any table, a key that is no flag of the command
and a value of the wrong type (``epochs = 1.7``, ``augment = "yes"``) are each an error naming the key or table
and, where one is near, the valid name meant (``difflib``); the ``KEY=VALUE`` tables are checked against the
fields they set (:func:`hypliloc.fieldcheck.check_fields`).
TOML has no null: a value written as the inline table ``{ none = true }`` (:data:`hypliloc.tomlwriter.NONE`, the
form :mod:`hypliloc.tomlwriter` gives a ``None``) is read as ``None`` (:func:`hypliloc.tomlwriter.decode_none`), in
a command's table and in a ``KEY=VALUE`` table alike (``metric = { none = true }`` is the file's ``--model-overrides metric=None``).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys
from pathlib import Path

from hypliloc import tomlwriter

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def load(path) -> dict:
    """The TOML file ``path`` as a dict; ValueError naming the file and the parser's message when it is not TOML,
    and naming the table or key (and the valid one nearest it) when a table is not a command's or a key lies
    outside any table (:func:`check_tables`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a valid TOML file ({err})") from None
    check_tables(data, path)
    return data


#: the subcommands that take ``--config FILE`` -> the module whose ``add_arguments`` defines their flags (the same
#: modules as ``hypliloc.cli.COMMANDS``; held here so that this module needs nothing from the CLI)
CONFIG_COMMANDS: dict[str, str] = {"train": "hypliloc.train", "evaluate": "hypliloc.evaluate", "bench": "hypliloc.bench"}


def _commands() -> tuple[str, ...]:
    return tuple(CONFIG_COMMANDS)


def _flags(command: str) -> set[str]:
    """The destinations of ``command``'s flags (its module's ``add_arguments``, plus ``--debug``)."""
    parser = argparse.ArgumentParser(add_help=False)
    importlib.import_module(CONFIG_COMMANDS[command]).add_arguments(parser)
    return {a.dest for a in parser._actions} | {"debug"}


def nearest(word: str, choices) -> str | None:
    """The entry of ``choices`` closest to ``word`` (``difflib.get_close_matches``), or None when none is close."""
    match = difflib.get_close_matches(word, sorted(choices), n=1)
    return match[0] if match else None


def _flag_owners(key: str) -> tuple[list[str], str | None, str | None]:
    """The commands with a flag ``key``; else the nearest flag of any command and that command (an error's hint:
    it builds each command's parser, importing its module)."""
    dest = key.replace("-", "_")
    dests = {command: _flags(command) for command in _commands()}
    owners = [c for c, d in dests.items() if dest in d]
    if owners:
        return owners, None, None
    for command, d in dests.items():
        near = nearest(dest, d)
        if near is not None:
            return [], near, command
    return [], None, None


def check_tables(data: dict, path) -> None:
    """Every top-level entry of a config file is a table named for a command that takes ``--config``; ValueError
    naming the first that is not, with the nearest command's table, or for a key the command(s) it is a flag of."""
    commands = _commands()
    tables = ", ".join(f"[{c}]" for c in commands)
    for key, value in data.items():
        if isinstance(value, dict) and key in commands:
            continue
        if isinstance(value, dict):
            near = nearest(key, commands)
            if near is not None:
                raise ValueError(f"{path}: unknown table [{key}]; did you mean [{near}]? (the tables: {tables})")
            owners, flag, command = _flag_owners(key)
            hint = (f"; {key} is a key of [{owners[0]}]" if owners else
                    f"; nearest key: {flag} of [{command}]" if flag else "")
            raise ValueError(f"{path}: unknown table [{key}]; the tables are the commands': {tables}{hint}")
        owners, flag, command = _flag_owners(key)
        if owners:
            where = " or ".join(f"[{c}]" for c in owners)
            hint = f"put it under {where}"
        elif flag:
            hint = f"no command has a key {key!r}; the nearest is {flag} of [{command}]"
        else:
            hint = f"no command has a key {key!r}; the keys go under {tables}"
        raise ValueError(f"{path}: {key} = {value!r} is outside any table; {hint}")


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


def _check_type(action: argparse.Action, value, where: str):
    """``value`` as the flag ``action`` would hold it; ValueError naming ``where`` and the type the flag takes.

    TOML has types of its own, so the file must give the flag's: an integer for ``type=int``, a number for
    ``type=float`` (an integer becomes a float, as on the command line), ``true`` / ``false`` for a switch or a
    boolean flag, a string for the rest; a flag of several values (``nargs``) takes an array of them."""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ValueError(f"{where} = {value!r}: expected true or false")
        return value
    if action.nargs not in (None, "?"):
        if not isinstance(value, list):
            raise ValueError(f"{where} = {value!r}: expected an array (--{action.dest.replace('_', '-')} takes "
                             "several values)")
        if isinstance(action.nargs, int) and len(value) != action.nargs:
            raise ValueError(f"{where} = {value!r}: expected an array of {action.nargs} values")
        return [_check_one(action, v, where) for v in value]
    return _check_one(action, value, where)


def _check_one(action: argparse.Action, value, where: str):
    from hypliloc.config import _bool

    kind = action.type
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} = {value!r}: expected an integer")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} = {value!r}: expected a number")
        return float(value)
    if kind is _bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} = {value!r}: expected true or false")
        return value
    if kind is None or kind is str or kind is Path:
        if not isinstance(value, str):
            raise ValueError(f"{where} = {value!r}: expected a string")
        return value
    return value  # a flag with a type of its own: argparse converts a string default with it


def apply_defaults(parser: argparse.ArgumentParser, table: dict, path, command: str) -> None:
    """Set ``parser``'s defaults from ``table`` (the file's ``[command]`` table); an unknown key (named with the
    nearest flag) or a value of the wrong type (named with the type wanted) is a ValueError."""
    actions = {a.dest: a for a in parser._actions if a.dest not in ("help", "config")}
    defaults, unknown = {}, []
    for key, value in table.items():
        dest = key.replace("-", "_")
        action = actions.get(dest)
        if action is None:
            unknown.append(key)
            continue
        where = f"{path}: [{command}] {key}"
        value = tomlwriter.decode_none(value)
        if value is None:
            if action.required:
                raise ValueError(f"{where} = {{ none = true }}: --{key.replace('_', '-')} needs a value")
            # the flag's "not given": the preset's value, as on the command line
        elif isinstance(action, argparse._AppendAction):  # KEY=VALUE flags: a table
            if not isinstance(value, dict):
                raise ValueError(f"{path}: [{command}] {key} must be a table of KEY = VALUE entries")
            value = [f"{k}={_as_literal(v)}" for k, v in value.items()]
        elif isinstance(value, dict):
            raise ValueError(f"{path}: [{command}] {key} is a table, but --{key.replace('_', '-')} takes one value")
        elif action.choices is not None and value not in action.choices:
            raise ValueError(f"{path}: [{command}] {key} = {value!r} is not one of {list(action.choices)}")
        else:
            value = _check_type(action, value, where)
            if isinstance(value, list):
                value = [_plain(v) for v in value]
        defaults[dest] = value
    if unknown:
        near = {k: nearest(k.replace("-", "_"), actions) for k in unknown}
        if any(near.values()):
            hint = "; ".join(f"{k}: did you mean {m}?" for k, m in near.items() if m)
        else:
            hint = f"known: {sorted(actions)}"
        raise ValueError(f"{path}: [{command}] has unknown keys {unknown}; {hint}")
    for dest, action in actions.items():
        if dest in defaults and action.required:
            action.required = False  # given by the file; the command line may still override it
    parser.set_defaults(**defaults)
