"""The preprocessed cache a training run uses, and a run's configuration fitted to it.

:func:`prepare_data` makes (or finds) the cache of a raw dataset that the configured model takes
(:func:`model_preprocess`: its point count, range image size and projections, then ``config.preprocess``);
:func:`prepare_data_once` does it from one process of a torchrun launch. :func:`fit_to_cache` records in a run's
configuration what a given cache was made with, and :func:`check_preprocess_given` refuses ``--preprocess``
settings that a given cache contradicts. ``hypliloc train --dataset`` (:mod:`hypliloc.train`), ``make demo``
(:mod:`hypliloc.demo`) and the studies call them.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path

import torch.distributed as dist

from hypliloc.config import TrainConfig
from hypliloc.distributed import env_local_rank, env_world_size, resolve_device, setup_distributed
from hypliloc.inputs import check_cache_fits

__all__ = ["model_preprocess", "prepare_data", "prepare_data_once", "fit_to_cache", "check_preprocess_given"]


def model_preprocess(config: TrainConfig) -> dict:
    """The PreprocessConfig fields the configured model fixes: its point count, range image size and projections."""
    from hypliloc.model import get_config

    mcfg = get_config(config.model, **config.model_overrides)
    return dict(
        num_points=mcfg.num_points,
        height=mcfg.image_shape[1],
        width=mcfg.image_shape[2],
        projection="+".join(m for m in mcfg.modalities if m != "3d") or "sph",
    )


def prepare_data(dataset: str, root: str, config: TrainConfig, cache: str | None = None, progress: bool = True):
    """Preprocess ``dataset`` at ``root`` to match the configured model (:func:`model_preprocess`, then
    ``config.preprocess``).

    The range image has the model's height with its rows spanning the sensor's whole vertical field of view. The
    published code instead feeds the bottom half of a 64-row image made by projection code it does not include; with
    the rows over the sensor's field of view that half sees only the ground within about 11 m of an HDL-32E (on the
    simulated city, nearest-neighbour retrieval on it places test scans worse than the constant mean pose, against a
    1.7 m median error on the full field of view), so it is an option: ``preprocess={"height": 64,
    "crop_bottom_half": True}`` for a 32-row model. The default equals a 64-row image over twice the field of view,
    extended upwards, with its empty upper half cropped.
    """
    from hypliloc.data.preprocess import PreprocessConfig, preprocess

    settings = PreprocessConfig(**{**model_preprocess(config), **config.preprocess})
    return preprocess(dataset, root, cache_dir=cache, config=settings, progress=progress)


def _cache_settings(data) -> dict:
    """The cache ``data``'s ``config.json`` (dataset, root, config), its ``config`` with every PreprocessConfig
    field: one a cache made before ``rotation_frame`` existed lacks is ``"world"``, as :meth:`PreprocessConfig.key`
    reads it."""
    settings = json.loads((Path(data) / "config.json").read_text())
    settings["config"] = {"rotation_frame": "world", **settings["config"]}
    return settings


def fit_to_cache(config: TrainConfig, data) -> TrainConfig:
    """``config`` for a run on the preprocessed cache ``data``, with ``preprocess`` what the cache was made with:
    each of its entries set to the cache's value, and every field in which the cache differs from what
    :func:`prepare_data` would make for ``config`` added, so the run's config.json / config.toml say what it trains
    on (and :func:`prepare_data` of the recorded config makes that cache). A config that describes its cache (one
    made by :func:`prepare_data` of it) is returned as it is.

    Raises:
        ValueError: no ``data``, or the cache does not fit the model (:func:`hypliloc.inputs.check_cache_fits`), the
            message ending with the ``hypliloc preprocess`` command that makes a cache that fits.
        FileNotFoundError: ``data`` does not exist or is no cache.
    """
    from hypliloc.data.preprocess import PreprocessConfig

    if data is None:
        raise ValueError("train() needs a preprocessed cache directory or datasets")
    if not Path(data).exists():
        raise FileNotFoundError(f"preprocessed cache not found: {data}")
    try:
        check_cache_fits(data, config.model, config.model_overrides)
    except ValueError as err:
        fix = _fitting_command(config, data)
        raise ValueError(f"{err}; {fix}" if fix else str(err)) from None
    made = dataclasses.asdict(PreprocessConfig(**_cache_settings(data)["config"]))  # checked by check_cache_fits
    asked = dataclasses.asdict(PreprocessConfig(**{**model_preprocess(config), **config.preprocess}))
    recorded = {**{k: made[k] for k in config.preprocess}, **{k: v for k, v in made.items() if v != asked[k]}}
    return dataclasses.replace(config, preprocess=recorded)


def _fitting_command(config: TrainConfig, data) -> str | None:
    """What makes a cache that fits ``config``'s model from the raw data the cache ``data`` was made from: the
    ``hypliloc preprocess`` command of :func:`prepare_data`'s settings (:func:`hypliloc.data.preprocess.command_for`,
    into the same cache directory), else ``hypliloc train --dataset``; None when ``data``'s config.json does not say
    its dataset and root."""
    from hypliloc.data.preprocess import PreprocessConfig, command_for

    try:
        settings = _cache_settings(data)
        dataset, root = settings["dataset"], settings["root"]
    except (KeyError, TypeError, ValueError):
        return None
    command = command_for(PreprocessConfig(**{**model_preprocess(config), **config.preprocess}), dataset, root,
                          Path(data).resolve().parent)
    if command is None:
        return f"hypliloc train --dataset {dataset} --root {shlex.quote(root)} makes one that fits"
    return f"this makes one that fits: {command}"


def check_preprocess_given(given: dict, data) -> None:
    """Refuse ``--preprocess`` settings (or a ``[train.preprocess]`` table's) ``given`` with the cache ``data``
    when they differ from the cache's, which fixed them when it was made: one ValueError naming each such setting,
    the value asked for and the cache's. A setting equal to the cache's passes."""
    if not given:
        return
    path = Path(data) / "config.json"
    try:
        made = _cache_settings(data)["config"]
    except (OSError, KeyError, TypeError, ValueError):  # no cache there: train() names what is wrong
        return
    differ = [f"{k}={v!r} (the cache has {made.get(k)!r})" for k, v in given.items()
              if json.loads(json.dumps(v)) != made.get(k)]
    if differ:
        raise ValueError(f"--preprocess (or [train.preprocess]) {', '.join(differ)}: a cache fixes its "
                         f"preprocessing ({path}); drop the setting to train on it, or make a cache with it "
                         "(hypliloc preprocess, or hypliloc train --dataset NAME --root DIR)")


def prepare_data_once(dataset: str, root: str, config: TrainConfig, cache: str | None, progress: bool = True):
    """:func:`prepare_data` run by one process: under torchrun (``WORLD_SIZE > 1``) the process group is joined
    first, rank 0 preprocesses (or finds the cache), and the other ranks wait at a barrier and take its cache path.

    Writing one cache from several processes at once would only repeat the work (each scan is written atomically)
    and race on the split files; on several nodes without a shared file system, rank 0's path must exist on every
    node (give ``--cache`` on a shared disk, or preprocess on each node first).
    """
    if env_world_size() <= 1:
        return prepare_data(dataset, root, config, cache, progress=progress)
    setup_distributed(resolve_device(config.device, env_local_rank()))
    box = [None]
    if dist.get_rank() == 0:
        try:
            box[0] = str(prepare_data(dataset, root, config, cache, progress=progress))
        finally:  # the others are released even when preprocessing fails (they then stop too)
            dist.broadcast_object_list(box, src=0)
    else:
        dist.broadcast_object_list(box, src=0)
    if box[0] is None:
        raise RuntimeError("rank 0 failed to preprocess the dataset (its error is above)")
    return Path(box[0])
