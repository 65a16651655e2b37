"""Checkpoints: the training-state layout, written atomically, read with ``weights_only=True``, holding every RNG
state a resume needs.

A checkpoint is a plain dict of tensors, dicts, lists, numbers and strings (no pickled classes), so
``torch.load(..., weights_only=True)`` reads it and a checkpoint file can never run code. Layout::

    {"format": 1, "epoch": int (epochs finished), "step": int, "config": TrainConfig as a dict,
     "model": state_dict, "loss": state_dict, "optimizer": state_dict, "scheduler": state_dict,
     "rng": rng_state(), "best": {"epoch", "t_mean"} or {}, "stats": {"t_mean": [3], "t_std": [3],
     "rotation_ref": [4]} (``PoseStats.to_state``; checkpoints from before the rotation reference lack it: identity),
     "data": {"cache": str or None, "cache_key": str or None},
     "batch": int (batches of epoch ``epoch + 1`` already trained; 0 at an epoch's end),
     "partial": None or {"sums", "n_batches", "skipped", "elapsed"} (that epoch's running means so far),
     "record": None or str (at an epoch's end: that epoch's log.jsonl line, JSON)}

:func:`training_state` builds it and :func:`restore_training_state` loads it back into a run's objects.
``best.pt`` leaves out ``optimizer``, ``scheduler``, ``rng``, ``batch``, ``partial`` and ``record`` (``RESUME_ONLY``:
weights, configs and data only: it is for evaluating);
``last.pt`` and the ``epoch-<N>.pt`` copies carry everything a resume needs. ``data`` names the preprocessing cache
trained on and its :func:`hypliloc.data.preprocess.cache_key` (None for data that is no cache, e.g. test fakes;
checkpoints written before it was recorded lack the entry).

Writing follows :mod:`hypliloc.atomic` (a temporary file in the same directory, flushed and fsync'ed,
``os.replace``'d over the target, the directory fsync'ed): a crash leaves either the old or the new file, never a
torn one, and a failed write (a full disk) raises :class:`hypliloc.runlock.WriteError` naming the target and leaves
the old file.
"""

from __future__ import annotations

import json
import os
import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hypgeo.nn.maps import migrate_log_c
from hypliloc import atomic
from hypliloc.runlock import writing

FORMAT = 1

#: the entries of a resumable checkpoint that best.pt leaves out
RESUME_ONLY = ("optimizer", "scheduler", "rng", "batch", "partial", "record")


def training_state(
    *,
    epoch: int,
    step: int,
    config: dict,
    model: torch.nn.Module,
    loss: torch.nn.Module,
    best: dict,
    stats: dict,
    data: dict,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler=None,
    batch: int = 0,
    partial: dict | None = None,
    record: dict | None = None,
) -> dict:
    """The checkpoint dict of the layout above, after ``epoch`` finished epochs and ``step`` optimiser steps.

    ``config`` is ``TrainConfig.to_dict()``, ``stats`` ``PoseStats.to_state()``, ``data`` :func:`data_identity`.
    With ``optimizer`` (and ``scheduler``) given it is a resumable checkpoint (``last.pt``, ``epoch-NNNN.pt``):
    their states, :func:`rng_state`, and where inside epoch ``epoch + 1`` a Ctrl-C stopped (``batch``,
    ``partial``) and, at an epoch's end, that epoch's log ``record`` (kept as a JSON string, so a resume can write
    a log line whose append failed); without, the weights-only ``best.pt``.
    """
    state = {
        "format": FORMAT,
        "epoch": epoch,
        "step": step,
        "config": config,
        "model": model.state_dict(),
        "loss": loss.state_dict(),
        "best": best,
        "stats": stats,
        "data": data,
    }
    if optimizer is not None:
        state.update(optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(), rng=rng_state(),
                     batch=batch, partial=partial, record=None if record is None else json.dumps(record))
    return state


@dataclass(frozen=True)
class ResumePoint:
    """Where a restored run continues: ``epoch`` epochs and ``step`` steps done, then ``batch`` batches of the next
    epoch with its running means ``partial`` (None at an epoch's end); ``best`` as saved."""

    epoch: int
    step: int
    best: dict
    batch: int
    partial: dict | None


def restore_training_state(state: dict, *, model: torch.nn.Module, loss: torch.nn.Module,
                           optimizer: torch.optim.Optimizer, scheduler) -> ResumePoint:
    """Load a resumable checkpoint (:func:`training_state` with an optimizer) into the run's objects, set every
    global RNG to its saved state, and return where the run continues.

    A checkpoint of the earlier learnable curvature ``c = exp(log_c)`` (keys ``...curvature.log_c``) resumes as
    ``c = softplus(isp_c)``: ``hypgeo.nn.maps.migrate_log_c`` converts the values (hypgeo's one place for it), and
    :func:`_carry_curvature_moments` converts the optimiser's moments of those parameters."""
    model_state = dict(state["model"])
    converted = migrate_log_c(model_state)
    model.load_state_dict(model_state)
    loss.load_state_dict(state["loss"])
    optimizer.load_state_dict(state["optimizer"])
    _carry_curvature_moments(model, optimizer, converted)
    scheduler.load_state_dict(state["scheduler"])
    point = ResumePoint(int(state["epoch"]), int(state["step"]), dict(state["best"]), int(state.get("batch", 0)),
                        state.get("partial"))
    set_rng_state(state["rng"])
    return point


#: per-parameter optimiser state that is linear / quadratic in the gradient (Adam, AdamW, SGD with momentum)
_LINEAR_MOMENTS = ("exp_avg", "momentum_buffer")
_QUADRATIC_MOMENTS = ("exp_avg_sq", "max_exp_avg_sq")


def _carry_curvature_moments(model: torch.nn.Module, optimizer: torch.optim.Optimizer, isp_keys: list[str]) -> None:
    r"""Express the optimiser's moments of each converted ``log_c`` in its new parameter ``isp_c`` (the keys
    ``isp_keys`` that ``migrate_log_c`` wrote).

    With :math:`\log c = \log \operatorname{softplus}(\mathrm{isp}_c)` the chain rule gives
    :math:`g_{\mathrm{isp}} = s\, g_{\log c}` with :math:`s = \sigma(\mathrm{isp}_c) / \operatorname{softplus}(
    \mathrm{isp}_c)` at the loaded value, so first moments are multiplied by ``s`` and second moments by ``s^2``:
    Adam's next step is then the one the old run would have taken, mapped into ``isp_c``.
    """
    done: set[int] = set()  # a curvature shared by several sub-layers has one key per sub-layer, one state
    for key in isp_keys:
        param = model.get_parameter(key)
        moments = optimizer.state.get(param)
        if not moments or id(param) in done:
            continue
        done.add(id(param))
        with torch.no_grad():
            isp = param.detach().double()
            s = (torch.sigmoid(isp) / torch.nn.functional.softplus(isp)).item()
            for name in _LINEAR_MOMENTS:
                if name in moments:
                    moments[name].mul_(s)
            for name in _QUADRATIC_MOMENTS:
                if name in moments:
                    moments[name].mul_(s * s)


def atomic_save(obj, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically (:func:`hypliloc.atomic.write`: temp file + fsync +
    ``os.replace`` + directory fsync).

    Raises:
        hypliloc.runlock.WriteError: an ``OSError`` on the way (a full disk: ``ENOSPC``), naming ``path``; the
            temporary file is removed and a previous ``path`` is left as it was.
    """
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        return atomic.write(path, lambda f: torch.save(obj, f), binary=True)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`atomic_save` with ``weights_only=True``.

    Raises FileNotFoundError for a missing file and ValueError for a file that is not one of our checkpoints.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling errors, truncated files, foreign formats
        # torch's message advises loading with weights_only=False, which would run the file's code: not given
        raise ValueError(
            f"cannot read checkpoint {path}: it is corrupt, truncated or not written by hypliloc train "
            f"({type(e).__name__}; hypliloc checkpoints hold only tensors, numbers and strings)"
        ) from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{path} is not a hypliloc checkpoint (format {FORMAT})")
    return ckpt


def check_finite_weights(state: dict, path) -> None:
    """Refuse a checkpoint whose weights hold a NaN or an infinity (a diverged run), naming the first such entry of
    ``state["model"]`` (in the network's order) and how many of its values are NaN / infinite.

    Raises:
        ValueError: a non-finite weight, naming ``path`` and the parameter.
    """
    for name, value in state["model"].items():
        if torch.is_tensor(value) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
            nan, inf = int(torch.isnan(value).sum()), int(torch.isinf(value).sum())
            raise ValueError(f"{path} holds non-finite weights: {name} has {nan} NaN and {inf} infinite of its "
                             f"{value.numel()} values (the training diverged?); evaluate an earlier checkpoint")


def data_identity(dataset) -> dict:
    """``{"cache": path or None, "cache_key": key or None}`` of a training split (a ``LidarPoseDataset`` has both)."""
    cache = getattr(dataset, "cache_dir", None)
    key = getattr(dataset, "cache_key", None)
    return {"cache": None if cache is None else str(Path(cache).resolve()), "cache_key": key}


def other_data_message(state: dict, checkpoint, dataset) -> str | None:
    """None when ``dataset`` is the data the checkpoint was trained on (or either side records no cache key), else
    a sentence naming both caches and keys."""
    saved = state.get("data") or {}
    current = data_identity(dataset)
    if saved.get("cache_key") is None or current["cache_key"] is None or saved["cache_key"] == current["cache_key"]:
        return None
    return (
        f"{checkpoint} was trained on cache {saved['cache_key']} ({saved.get('cache')}), but the data given is cache "
        f"{current['cache_key']} ({current['cache']})"
    )


def rng_state() -> dict:
    """Every global RNG state as tensors / lists (loadable with ``weights_only=True``)."""
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": np_name,
            "keys": torch.from_numpy(np_keys.astype(np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "gauss": float(np_gauss),
        },
        "python": {"version": int(py_version), "state": list(py_state), "gauss": py_gauss},
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` captured."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
