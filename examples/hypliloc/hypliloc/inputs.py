"""What a model takes from the data: the dataset modalities that feed it, a batch as its arguments, and whether a
preprocessing cache fits it. Training and evaluation both import this module (and neither imports the other).

Names: the model's modalities are ``model.config.modalities`` among ``("3d", "sph", "bev")``
(:class:`hypliloc.model.ModelConfig`); the dataset's are ``("points", "sph", "bev")``
(:class:`hypliloc.data.dataset.LidarPoseDataset`). A batch is the dataset's dict: ``points: (B, N, 3)``,
``image: (B, C, H, W)`` (the first image modality), optional ``bev: (B, C', H', W')``, targets ``t, q: (B, 3)``.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

__all__ = ["model_modalities", "model_inputs", "batch_to", "check_cache_fits"]

#: the dataset modality that carries each model modality
DATASET_MODALITY = {"3d": "points", "sph": "sph", "bev": "bev"}


def _config_modalities(model: nn.Module) -> tuple[str, ...]:
    """The model's inputs among ("3d", "sph", "bev") (``model.config.modalities``; default 3d + sph)."""
    return tuple(getattr(getattr(model, "config", None), "modalities", ("3d", "sph")))


def model_modalities(model: nn.Module) -> tuple[str, ...]:
    """The dataset modalities ("points", "sph", "bev") that feed a model."""
    return tuple(DATASET_MODALITY[m] for m in _config_modalities(model))


def model_inputs(batch: dict) -> tuple:
    """``(points, image, bev)`` for ``model(points, image, bev=bev)`` from a dataset batch (absent ones None).

    The dataset stores the first image modality under "image" (the BEV image when there is no spherical one) and a
    second under "bev"; the model reads its BEV image from ``image`` when it has no spherical branch.
    """
    return batch.get("points"), batch.get("image"), batch.get("bev")


def batch_to(batch: dict, device: torch.device) -> dict:
    """The batch with every tensor moved to ``device`` (non-blocking); other entries (run names) as they are."""
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def check_cache_fits(cache_dir, model: str, overrides: dict, what: str = "the model") -> None:
    """Refuse, naming both sides, a cache whose inputs the model preset ``model`` (with ``overrides``) cannot take:
    its point count, range image ``(H, W)`` or BEV image size differ, or it lacks a projection the model needs.

    Read from the cache's ``config.json`` before any data is loaded, so the error comes before the model meets a
    wrongly shaped batch.

    Raises:
        FileNotFoundError: ``cache_dir`` holds no ``config.json``.
        ValueError: the file is not a cache's settings, or the cache does not fit (every difference named).
    """
    from hypliloc.data.preprocess import PreprocessConfig
    from hypliloc.model import get_config

    path = Path(cache_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file ({cache_dir} is not a preprocessing cache)")
    try:
        cfg = PreprocessConfig(**json.loads(path.read_text())["config"])
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a preprocessing cache's settings ({err})") from None
    m = get_config(model, **overrides)
    problems = []
    if "3d" in m.modalities and cfg.num_points != m.num_points:
        problems.append(f"{cfg.num_points} points per scan, the model takes {m.num_points}")
    for mod, shape, cached in (("sph", m.image_shape, cfg.image_shape), ("bev", m.bev_shape,
                                                                         (cfg.bev_height, cfg.bev_width))):
        if mod not in m.modalities:
            continue
        if mod not in cfg.projections:
            problems.append(f"no {mod} image (projection {cfg.projection!r}), the model needs one")
        elif tuple(cached) != tuple(shape[1:]):
            problems.append(f"{mod} images of {cached[0]} x {cached[1]}, the model takes {shape[1]} x {shape[2]}")
    if problems:
        raise ValueError(
            f"cache {cache_dir} does not fit {what} (model preset {model!r}"
            + (f" with {overrides}" if overrides else "")
            + "): the cache has "
            + "; ".join(problems)
            + ". Preprocess for this model or pick the model preset the cache was made for"
        )
