"""Studies of many training runs (the demo, the ablation tables, the branch study): which runs are done, training
and evaluating one, sharing one run between equal networks, the time left, and the mean +- std over seeds.

A study run lives in a directory ``RUN/``::

    RUN/model.json             the run's whole resolved ModelConfig (config.json names only the preset)
    RUN/train/                 ``hypliloc train`` output (config.json, last.pt, best.pt, log.jsonl, ...)
    RUN/eval/metrics.json      ``hypliloc evaluate`` output of ``train/best.pt`` on the test split
    RUN/timing.json            wall, training and evaluation seconds of the last call (:func:`timed_run`)

and is in one of three states (:func:`run_state`): ``"fresh"`` (nothing trained), ``"partial"`` (a ``last.pt``,
not yet evaluated: training resumes exactly, :func:`hypliloc.train.train` with ``resume=True``) or ``"done"``
(evaluated). A directory holding a run of another configuration is refused with a ValueError naming the fields,
never mixed in. The demo keeps its training in ``OUT/train`` and evaluates into ``OUT`` itself, so it asks only
how far its training got (:func:`training_progress`).

A study that keeps its results in the repository writes each finished run's record (:func:`write_record`:
``hypliloc.record``'s files plus ``timing.json``) under ``docs/runs/<study>/`` and asks :func:`record_state`
whether a run is recorded already, so it continues on a machine whose ``runs/`` is empty.

Runs whose networks are equal share one directory, named after the first of them in the study's order
(:func:`shared_name`). :func:`estimate_remaining` predicts the time left from the finished runs' seconds per epoch
in the same cost class.
"""

from __future__ import annotations

import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Hashable, Iterable
from pathlib import Path

from hypliloc.config import TrainConfig
from hypliloc.tomlwriter import decode_none

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "training_progress",
    "resolved_model",
    "run_state",
    "trained_epochs",
    "train_and_evaluate",
    "eval_device",
    "shared_name",
    "estimate_remaining",
    "mean_std",
    "format_mean_std",
    "record_state",
    "write_record",
    "TIMING_FILE",
]

#: a record's study timing (wall, training and evaluation seconds of the run), beside hypliloc.record's files
TIMING_FILE = "timing.json"


def _jsonable(d: dict) -> dict:
    return json.loads(json.dumps(d))


def _differences(saved: dict, wanted: dict, ignore: Iterable[str] = ()) -> list[str]:
    """The keys whose values differ between two configuration dicts (a key missing on one side differs)."""
    skip = set(ignore)
    return sorted(k for k in set(saved) | set(wanted) if k not in skip and saved.get(k) != wanted.get(k))


def _refuse_other_config(saved: dict, wanted: dict, what: str, kept: str, fix: str) -> None:
    """Raise ``ValueError("WHAT fields [...]: KEPT {...}, wanted {...}); FIX")`` when ``saved`` and ``wanted`` differ
    in any field but the device; ``what`` opens the message and its parenthesis."""
    differ = _differences(saved, wanted, ignore=("device",))
    if differ:
        raise ValueError(f"{what} fields {differ}: {kept} { {k: saved.get(k) for k in differ} }, wanted "
                         f"{ {k: wanted.get(k) for k in differ} }); {fix}")


def training_progress(train_dir: Path, config: TrainConfig) -> str:
    """``"done"`` (``train_dir/last.pt`` has ``config.epochs`` epochs), ``"partial"`` (fewer: resume it) or
    ``"fresh"`` (no ``last.pt``).

    Raises:
        ValueError: ``last.pt`` was trained with another configuration (both given).
    """
    last = Path(train_dir) / "last.pt"
    if not last.exists():
        return "fresh"
    from hypliloc.checkpoint import load_checkpoint

    state = load_checkpoint(last)
    if _differences(state["config"], config.to_dict()):
        raise ValueError(
            f"{train_dir} holds a run with another configuration; remove it or pass another --out "
            f"(saved {state['config']}, wanted {config.to_dict()})"
        )
    return "done" if state["epoch"] >= config.epochs else "partial"


def resolved_model(config: TrainConfig) -> dict:
    """The run's whole ``ModelConfig`` as JSON: config.json names only the model preset and its overrides, so a
    later change of the preset itself is caught by comparing this (``RUN/model.json``)."""
    from hypliloc.model import get_config

    return _jsonable(get_config(config.model, **config.model_overrides).to_dict())


def run_state(directory: Path, config: TrainConfig) -> str:
    """"done" (metrics.json written), "partial" (last.pt short of its epochs or not yet evaluated) or "fresh".

    Raises:
        ValueError: the directory holds a run of another training or model configuration (fields named; the
            device may differ).
    """
    for name, wanted in (("train/config.json", _jsonable(config.to_dict())), ("model.json", resolved_model(config))):
        saved_path = directory / name
        if not saved_path.is_file():
            continue
        _refuse_other_config(json.loads(saved_path.read_text()), wanted, f"{directory} holds a run with another "
                             f"configuration ({name}", "saved", "remove it or choose another --out")
    if (directory / "eval" / "metrics.json").is_file():
        return "done"
    return "partial" if (directory / "train" / "last.pt").is_file() else "fresh"


def trained_epochs(train_dir: Path) -> int:
    """The epochs that ``train_dir/last.pt`` finished."""
    from hypliloc.checkpoint import load_checkpoint

    return int(load_checkpoint(Path(train_dir) / "last.pt")["epoch"])


def eval_device(config: TrainConfig) -> str:
    """The device a run's evaluation uses: its training device, resolved (``"auto"`` -> cuda or cpu)."""
    from hypliloc.distributed import resolve_device

    return str(resolve_device(config.device))


def train_and_evaluate(config: TrainConfig, cache: Path, directory: Path, *, progress: bool = False) -> dict:
    """Train (or resume) one run into ``directory/train`` and evaluate its best.pt on the test runs into
    ``directory/eval``; returns ``{"metrics": metrics.json content, "train_s", "eval_s", "epochs_trained"}``.

    Raises:
        ValueError: the run is done already, or ``directory`` holds another configuration's (:func:`run_state`).
    """
    from hypliloc.evaluate import evaluate
    from hypliloc.train import train

    state = run_state(directory, config)
    if state == "done":
        raise ValueError(f"{directory} is already evaluated; nothing to do")
    t0 = time.perf_counter()
    trained = 0
    resume = state == "partial"
    done_epochs = trained_epochs(directory / "train") if resume else 0
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "model.json").write_text(json.dumps(resolved_model(config), indent=2) + "\n")
    if done_epochs < config.epochs:
        train(config, cache, directory / "train", resume=resume, progress=progress)
        trained = config.epochs - done_epochs
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    metrics = evaluate(
        directory / "train" / "best.pt", cache, directory / "eval", split="test",
        batch_size=config.eval_batch_size, device=eval_device(config), plot=False, verbose=False,
    )
    return {"metrics": metrics, "train_s": train_s, "eval_s": time.perf_counter() - t0, "epochs_trained": trained}


def stamped(msg: str) -> None:
    """Print ``[HH:MM:SS] msg`` to stdout, flushed (the progress lines of the study scripts)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def timed_run(config: TrainConfig, cache: Path, directory: Path, name: str,
              log: Callable[[str], None] = stamped) -> dict:
    """:func:`train_and_evaluate`, timed: writes ``directory/timing.json`` (``{"wall_s", "train_s", "eval_s",
    "epochs_trained"}``) and logs ``name``'s test errors (mean / median) and wall time through ``log``.

    Returns :func:`train_and_evaluate`'s dict with ``"wall_s"`` added. Raises what it raises.
    """
    t0 = time.perf_counter()
    result = train_and_evaluate(config, cache, directory)
    result["wall_s"] = time.perf_counter() - t0
    timing = {k: result[k] for k in ("wall_s", "train_s", "eval_s", "epochs_trained")}
    (directory / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    m = result["metrics"]["mean"]
    log(f"{name}: t {m['t_mean']:.2f}/{m['t_median']:.2f} m r {m['r_mean']:.2f}/{m['r_median']:.2f} deg "
        f"in {result['wall_s']:.0f} s")
    return result


def shared_name(name: str, order: Iterable[str], network: Callable[[str], Hashable]) -> str:
    """The first of ``order`` whose ``network(...)`` equals ``network(name)``: the name of the run that equal
    networks share (``name`` itself when none of ``order`` matches)."""
    wanted = network(name)
    for other in order:
        if network(other) == wanted:
            return other
    return name


def estimate_remaining(todo: list[tuple[str, int]], epochs: dict[tuple[str, int], int], timings: dict,
                       cost_class: Callable[[str], str]) -> str:
    """The wall time left for the runs ``todo`` (``(name, seed)`` keys, ``epochs[key]`` epochs each), in words.

    ``timings["NAME/seedK"] = {"train_s", "eval_s", "epochs_trained"}`` of finished runs give seconds per epoch;
    a run is estimated from the mean rate of the finished runs of its ``cost_class(name)``, or of all finished
    runs when its class has none.
    """
    if not todo:
        return "nothing to do"
    per_epoch: dict[str, list[float]] = {}
    for key, t in timings.items():
        if t["epochs_trained"] > 0:
            name = key.rsplit("/", 1)[0]
            per_epoch.setdefault(cost_class(name), []).append((t["train_s"] + t["eval_s"]) / t["epochs_trained"])
    total, unknown = 0.0, 0
    for key in todo:
        rates = per_epoch.get(cost_class(key[0])) or [r for v in per_epoch.values() for r in v]
        if not rates:
            unknown += 1
            continue
        total += statistics.fmean(rates) * epochs[key]
    if unknown == len(todo):
        return "unknown until a run has finished"
    text = f"about {total / 60:.0f} min" if total >= 60 else "under a minute"
    return text + (f" (+{unknown} runs of unmeasured cost)" if unknown else "")


def mean_std(values: list[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof 1; None for a single value) of ``values``.

    Raises:
        ValueError: ``values`` is empty or holds a NaN / None.
    """
    if not values:
        raise ValueError("mean_std of no values")
    bad = [v for v in values if v is None or not math.isfinite(v)]
    if bad:
        raise ValueError(f"mean_std: non-finite values {bad} among {values}")
    if len(values) == 1:
        return float(values[0]), None
    return statistics.fmean(values), statistics.stdev(values)


def format_mean_std(values: list[float], digits: int = 2) -> str:
    """``"m ± s"`` with ``digits`` decimals (``"m"`` alone for one value, ``"not yet run"`` for none)."""
    if not values:
        return "not yet run"
    m, s = mean_std(values)
    return f"{m:.{digits}f}" if s is None else f"{m:.{digits}f} ± {s:.{digits}f}"


def record_state(directory: Path, config: TrainConfig) -> str:
    """``"done"`` (a whole record of ``config``'s run) or ``"fresh"`` (no record: the directory is absent or empty).

    The record's ``run.json`` ``configs["train"]`` and ``configs["model"]`` and its ``config.toml`` ``[train]``
    table are compared with ``config`` (and its resolved ``ModelConfig``) as ``hypliloc.study.run_state`` compares
    a run directory: every field but the device.

    Raises:
        ValueError: the record was made with another configuration (the file and the fields named, with the
            recorded and the wanted values), or it is incomplete (the missing files named).
    """
    from hypliloc.record import RUN_FILES

    directory = Path(directory)
    if not directory.is_dir() or not any(directory.iterdir()):
        return "fresh"
    missing = [name for name in RUN_FILES if not (directory / name).is_file()]
    if missing:
        raise ValueError(f"{directory} is an incomplete record (missing {', '.join(missing)}); remove it and run "
                         "again")
    train = _jsonable(config.to_dict())
    configs = json.loads((directory / "run.json").read_text()).get("configs") or {}
    toml = decode_none(tomllib.loads((directory / "config.toml").read_text()).get("train", {}))
    toml.pop("data", None)  # the cache it trained on: where, not what (the settings are the config's preprocess)
    checks = (
        ("run.json configs.train", configs.get("train"), train),
        ("run.json configs.model", configs.get("model"), resolved_model(config)),
        # TOML has no null: a None (a model override such as metric=None) is { none = true } there
        ("config.toml [train]", toml, train),
    )
    for name, saved, wanted in checks:
        if not isinstance(saved, dict):
            raise ValueError(f"{directory}: the record has no {name}; remove it and run again")
        _refuse_other_config(_jsonable(saved), wanted, f"{directory} is a record of another configuration ({name}",
                             "recorded", "remove it or choose another --record")
    return "done"


def write_record(directory: Path, dest: Path, root: Path, timing: dict | None = None) -> None:
    """Write the record of the finished run in ``directory`` (``train/`` and ``eval/metrics.json``) to ``dest``
    with ``hypliloc.record.write_run_record`` (paths relative to ``root``), plus ``timing.json`` when ``timing``
    is known; staged in a hidden directory beside ``dest`` and renamed into place, so ``dest`` is whole or absent.

    Raises:
        FileNotFoundError: the run is not finished (the missing files named).
        FileExistsError: ``dest`` holds files already.
    """
    from hypliloc.record import write_run_record

    directory, dest = Path(directory), Path(dest)
    if dest.is_dir() and any(dest.iterdir()):
        raise FileExistsError(f"{dest} holds files already; not overwritten")
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".partial", dir=dest.parent))
    try:
        staged = staging / "record"
        write_run_record(directory, staged, root=root, metrics="eval/metrics.json")
        if timing is not None:
            (staged / TIMING_FILE).write_text(json.dumps(timing, indent=2) + "\n")
        if dest.is_dir():
            dest.rmdir()  # empty (checked above): rename needs the place free
        staged.rename(dest)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
