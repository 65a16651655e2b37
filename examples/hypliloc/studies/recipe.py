"""A study's recipe: a committed TOML file beside the studies (``recipes/NAME.toml``) that says what its runs are
trained with, read and checked here so a typo is an error naming the file, never a silently different study.

:func:`load` checks the file's keys and their types (a count, ``epochs`` or ``seeds``, at least 1) and returns its
tables with every array made a tuple; :func:`check_fields` checks that a table's keys are fields of a dataclass
(``TrainConfig``, ``ModelConfig``, ...), as the study applies them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: its backport, a dependency of hypliloc there
    import tomli as tomllib

#: the directory of the committed recipes
RECIPES = Path(__file__).resolve().parent / "recipes"
#: the TOML value types a recipe key may have, as error messages name them
_KINDS = {str: "a string", int: "an integer", float: "a number", dict: "a table"}
#: the keys that count something: at least 1
COUNTS = ("epochs", "seeds")

__all__ = ["load", "check_fields", "COUNTS", "RECIPES"]


def _tuples(value):
    """``value`` with every TOML array made a tuple, inside tables too (the form ModelConfig's and SimConfig's
    sequence fields hold, so a recipe compares equal to the configuration a record was made with)."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def load(path: str | Path, keys: Mapping[str, type]) -> dict:
    """The recipe in the TOML file ``path``, which must hold exactly ``keys`` (``{key: str, int, float or dict}``),
    arrays as tuples, tables in the file's order.

    Raises:
        ValueError: ``path`` is not TOML, lacks a key or has another, holds a value of another type, or a count
            (:data:`COUNTS`) below 1 (each naming the file and the value).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a TOML file: {err}") from err
    missing, unknown = sorted(set(keys) - set(data)), sorted(set(data) - set(keys))
    if missing or unknown:
        raise ValueError(f"{path}: the recipe needs exactly the keys {', '.join(keys)}; missing: "
                         f"{', '.join(missing) or 'none'}, unknown: {', '.join(unknown) or 'none'}")
    for key, kind in keys.items():
        value = data[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ValueError(f"{path}: {key} must be {_KINDS[kind]}, got {value!r}")
        if key in COUNTS and value < 1:
            raise ValueError(f"{path}: {key} must be >= 1, got {value}")
    return _tuples(data)


def check_fields(path: str | Path, name: str, table: Mapping, config: type) -> None:
    """Refuse (ValueError naming the file, the table ``name`` and the key) a key of ``table`` that the dataclass
    ``config`` has no field of."""
    bad = sorted(set(table) - {f.name for f in dataclasses.fields(config)})
    if bad:
        raise ValueError(f"{path}: [{name}] has no field {', '.join(bad)}")
