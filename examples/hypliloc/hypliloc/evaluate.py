"""``hypliloc evaluate``: a checkpoint's pose errors per test run, the constant-pose baseline, the outlier table.

Predictions are de-normalised with the target statistics the checkpoint was trained with
(``hypliloc.data.dataset.PoseStats``: ``t = t_norm * std + mean``, rotation ``q_ref exp(u)`` from the predicted
log-quaternion ``u``); the ground
truth is the evaluated cache's own poses; errors as in :mod:`hypliloc.metrics`.
Outputs in ``--out``:

* ``metrics.json``: ``{"runs": {RUN: {t_mean, t_median, r_mean, r_median, n}}, "mean": {...}, "baseline": {...},
  "baseline_runs": {...}, "retrieval": {...}, "retrieval_runs": {...}, "retrieval_descriptor", "outlier_filter":
  {...}, "error_filter": {...}, "heads": {HEAD: {...}}, "split", "checkpoint", "epoch", "cache", "cache_key",
  "trained_on"}`` (the checkpoint's absolute path, the evaluated cache, its key and the key trained on);
* ``run.json``: provenance (:mod:`hypliloc.provenance`), with the autocast precision decided for ``--amp``
  (``"precision"``: ``auto`` is bfloat16 where the device computes it natively, else float32;
  :mod:`hypliloc.precision`); ``config.toml``: the flags as resolved (``--config``);
  (metres, degrees; ``mean`` is the unweighted mean over runs, ``baseline`` the same for the constant predictor
  of the training runs' mean pose, ``retrieval`` for the pose of the nearest training scan by range image
  (:mod:`hypliloc.retrieval`): the model should land between "knows nothing" and "looks it up");
* ``trajectory.png``: ground truth beside prediction per run (hypliloc.plots);
* ``predictions.npz``: per-pose predicted / true positions and quaternions, errors and run names.

Every input (the checkpoint, its weights finite, the cache fitting it and being the one trained on, the device) is
checked before ``--out`` is created or written (:func:`load_inputs`). metrics.json is written last: an ``--out``
holding one holds a complete evaluation, which ``hypliloc evaluate`` replaces only with ``--overwrite``
(:func:`claim_out_dir`); a training run's directory is refused (its config.toml and run.json would be replaced).

The outlier-filter tables (supplement, "Performance After Outlier Filtering") pool the poses of all evaluated runs.
``outlier_filter`` follows the supplement: a prediction farther than the threshold from every training pose is
discarded. ``error_filter`` keeps the poses whose translation *error* is below the threshold (an oracle view that
needs ground truth, given for comparison).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from hypliloc import atomic
from hypliloc import checkpoint as ckpt_io
from hypliloc import metrics as M
from hypliloc import runlock
from hypliloc.checkpoint import load_checkpoint, other_data_message
from hypliloc.config import AMP_MODES
from hypliloc.data import poses
from hypliloc.data.dataset import PoseStats
from hypliloc.distributed import resolve_device
from hypliloc.inputs import check_cache_fits, model_inputs, model_modalities
from hypliloc.model import speedups
from hypliloc.precision import announce, precision_record, resolve_amp
from hypliloc.provenance import record_precision, run_record, write_run_json
from hypliloc.retrieval import RANGE_IMAGE_DESCRIPTOR, retrieve


@torch.inference_mode()
def predict(
    model: nn.Module,
    dataset,
    *,
    batch_size: int = 32,
    device: torch.device | str = "cpu",
    amp: str = "none",
    num_workers: int = 0,
    progress: bool = False,
) -> dict:
    """Run the model over ``dataset`` in order, in eval mode with its batch norms folded
    (:func:`hypliloc.model.speedups.fold_batch_norms`); a model that was training is put back into training mode,
    which unfolds them.

    Returns numpy arrays ``t_pred, t_gt: (N, 3)`` (normalised; the prediction is the model's answer, the fused
    head), ``u_pred, u_gt: (N, 3)`` (log-quaternions), ``run: (N,)`` run names, and ``heads``: ``{name: {"t_pred",
    "u_pred"}}`` for every head of the output (diagnostics: which branch learned what). ``progress``: a progress
    bar on stderr. ``amp``: ``"bf16"`` (bfloat16 autocast) or ``"none"``, a decided mode (``"auto"`` is resolved
    first: :func:`hypliloc.precision.resolve_amp`).
    """
    if amp not in ("none", "bf16"):
        raise ValueError(f"predict needs amp 'none' or 'bf16', got {amp!r} (resolve 'auto' first)")
    device = torch.device(device)
    was_training = model.training
    speedups.fold_batch_norms(model.eval())  # once for the pass; model.train() unfolds them
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    out: dict[str, list] = {"t_pred": [], "u_pred": [], "t_gt": [], "u_gt": [], "run": []}
    heads: dict[str, dict[str, list]] = {}
    for batch in tqdm(loader, desc="evaluate", unit="batch", disable=not progress, leave=False, file=sys.stderr):
        points, image, bev = (x.to(device) if x is not None else None for x in model_inputs(batch))
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp == "bf16"):
            y = model(points, image, bev=bev)
        out["t_pred"].append(y["t"].float().cpu().numpy())
        out["u_pred"].append(y["q"].float().cpu().numpy())
        out["t_gt"].append(batch["t"].numpy())
        out["u_gt"].append(batch["q"].numpy())
        out["run"].extend(str(r) for r in batch["run"])
        for name, h in y.get("heads", {}).items():
            acc = heads.setdefault(name, {"t_pred": [], "u_pred": []})
            acc["t_pred"].append(h["t"].float().cpu().numpy())
            acc["u_pred"].append(h["q"].float().cpu().numpy())
    model.train(was_training)
    if not out["run"]:
        raise ValueError("the dataset to evaluate is empty")
    res = {k: np.concatenate(v).astype(np.float64) for k, v in out.items() if k != "run"}
    res["run"] = np.asarray(out["run"])
    res["heads"] = {n: {k: np.concatenate(v).astype(np.float64) for k, v in h.items()} for n, h in heads.items()}
    return res


def head_metrics(pred: dict, stats: PoseStats, truth: tuple) -> dict:
    """``{head: mean-over-runs summary}`` of every head in :func:`predict`'s output (``truth`` as in
    :func:`pose_errors`)."""
    res = {}
    for name, h in pred.get("heads", {}).items():
        e = pose_errors({**pred, **h}, stats, truth)
        res[name] = M.per_run_metrics(e["t_err"], e["r_err"], e["run"])["mean"]
    return res


def pose_errors(pred: dict, stats: PoseStats, truth: tuple) -> dict:
    """Metric poses and per-pose errors from :func:`predict`'s output.

    The prediction is de-normalised with the statistics the model was trained with (``stats``, the checkpoint's);
    the ground truth ``truth = (t_gt (N, 3) metres, q_gt (N, 4))`` comes from the evaluated data itself
    (:func:`ground_truth`), never from the model's statistics. Adds ``t_pred_m, t_gt_m: (N, 3)``,
    ``q_pred, q_gt: (N, 4)``, ``t_err, r_err: (N,)``.
    """
    t_pred, q_pred = stats.denormalise(pred["t_pred"]), stats.rotation(pred["u_pred"])
    t_gt, q_gt = (np.asarray(a, dtype=np.float64) for a in truth)
    if t_gt.shape != t_pred.shape:
        raise ValueError(f"{len(t_gt)} ground-truth poses for {len(t_pred)} predictions")
    return {
        **pred,
        "t_pred_m": t_pred,
        "t_gt_m": t_gt,
        "q_pred": q_pred,
        "q_gt": q_gt,
        "t_err": M.translation_errors(t_pred, t_gt),
        "r_err": M.rotation_errors_deg(q_pred, q_gt),
    }


def validate(model: nn.Module, dataset, stats: PoseStats, config, device) -> dict:
    """The validation summary the training loop logs: the mean over validation runs of the four statistics,
    plus ``"runs"`` per run and ``"heads"`` (the same means for every head of the model); in the precision
    ``config.amp`` resolves to on ``device`` (:func:`hypliloc.precision.resolve_amp`, as the training step)."""
    amp, _ = resolve_amp(config.amp, device)
    raw = predict(model, dataset, batch_size=config.eval_batch_size, device=device, amp=amp)
    truth = ground_truth(dataset)
    pred = pose_errors(raw, stats, truth)
    res = M.per_run_metrics(pred["t_err"], pred["r_err"], pred["run"])
    return {**res["mean"], "runs": res["runs"], "heads": head_metrics(raw, stats, truth)}


def ground_truth(dataset) -> tuple[np.ndarray, np.ndarray]:
    """The split's own poses ``(t (N, 3) metres, q (N, 4))`` in item order (see :func:`dataset_poses`), its
    normalised targets read back with *its own* statistics when it has no pose matrices."""
    return dataset_poses(dataset, PoseStats.of(dataset.stats))


def dataset_poses(dataset, stats: PoseStats) -> tuple[np.ndarray, np.ndarray]:
    """All poses of a dataset split in metres / unit quaternions: ``(t (N, 3), q (N, 4))``.

    Uses the split's ground-truth pose matrices when it has them (``dataset.poses: (N, 4, 4)``, metres), else
    reads every item's normalised ``t`` (de-normalised with ``stats``) and log-quaternion ``q``.
    """
    mats = getattr(dataset, "poses", None)
    if isinstance(mats, np.ndarray) and mats.ndim == 3 and mats.shape[1:] == (4, 4):
        if mats.shape[0] == 0:
            raise ValueError("the split is empty: no poses")
        return mats[:, :3, 3].astype(np.float64), poses.matrix_to_quaternion(mats[:, :3, :3])
    items = [dataset[i] for i in range(len(dataset))]
    if not items:
        raise ValueError("the split is empty: no poses")
    t = np.stack([np.asarray(it["t"], dtype=np.float64) for it in items])
    u = np.stack([np.asarray(it["q"], dtype=np.float64) for it in items])
    return stats.denormalise(t), stats.rotation(u)


def compute_metrics(
    pred: dict, t_train: np.ndarray, q_train: np.ndarray, retrieved=None, thresholds=M.OUTLIER_THRESHOLDS
) -> dict:
    """metrics.json's content (less the provenance keys) from :func:`pose_errors` output and the training poses;
    ``retrieved: (N,)`` (:func:`hypliloc.retrieval.retrieve`) adds the ``retrieval`` blocks."""
    res = M.per_run_metrics(pred["t_err"], pred["r_err"], pred["run"])
    base = M.constant_baseline(t_train, q_train, pred["t_gt_m"], pred["q_gt"], pred["run"])
    dist_to_train = M.nearest_distance(pred["t_pred_m"], t_train)
    extra = {}
    if retrieved is not None:
        ret = M.retrieval_errors(t_train, q_train, retrieved, pred["t_gt_m"], pred["q_gt"], pred["run"])
        extra = {"retrieval": ret["mean"], "retrieval_runs": ret["runs"], "retrieval_descriptor": RANGE_IMAGE_DESCRIPTOR}
    return {
        "runs": res["runs"],
        "mean": res["mean"],
        "baseline": base["mean"],
        "baseline_runs": base["runs"],
        "baseline_pose": base["pose"],
        **extra,
        "outlier_filter": {
            "criterion": "distance from the predicted position to the nearest training pose (m)",
            "rows": M.outlier_filter_table(pred["t_err"], pred["r_err"], dist_to_train, thresholds),
        },
        "error_filter": {
            "criterion": "translation error (m), oracle",
            "rows": M.outlier_filter_table(pred["t_err"], pred["r_err"], pred["t_err"], thresholds),
        },
    }


def model_from_checkpoint(state: dict, checkpoint="the checkpoint") -> nn.Module:
    """The network of a checkpoint: built from its TrainConfig's model preset and overrides with the fast kernels
    it was trained with (:meth:`hypliloc.model.HypLiLoc.use_fast_kernels`), weights loaded."""
    from hypliloc.model import build_model

    try:
        cfg = state["config"]
        model = build_model(cfg["model"], **cfg["model_overrides"]).use_fast_kernels()
        model.load_state_dict(state["model"])
    except (KeyError, TypeError, RuntimeError) as err:  # missing entries, weights of another network
        raise ValueError(f"{checkpoint}: its weights do not build the network it names ({err})") from err
    return model


@dataclass(frozen=True)
class Inputs:
    """An evaluation's inputs, read and checked (:func:`load_inputs`): the checkpoint's ``state``, the network
    with its weights on ``device``, the ``datasets`` ({"train", split}), the autocast ``precision`` decided and
    ``mismatch``, the sentence naming the other cache when the data is not the one trained on (else None)."""

    checkpoint: Path
    split: str
    state: dict
    model: nn.Module
    datasets: dict
    device: torch.device
    precision: dict
    mismatch: str | None


def load_inputs(
    checkpoint: str | os.PathLike,
    data: str | os.PathLike | None,
    *,
    split: str = "test",
    device: str = "auto",
    amp: str = "auto",
    model: nn.Module | None = None,
    datasets: dict | None = None,
    other_data: bool = False,
) -> Inputs:
    """Read and check everything an evaluation needs, writing nothing: the split, the device, the checkpoint
    (readable, weights that build its network and are finite: :func:`hypliloc.checkpoint.check_finite_weights`),
    the cache (there, fits the network, the one trained on unless ``other_data``). Arguments as :func:`evaluate`'s.

    Raises:
        FileNotFoundError: no checkpoint or no cache at the path given.
        ValueError: any other of the checks above (naming the value and the file).
    """
    if split not in ("test", "val"):
        raise ValueError(f"split must be 'test' or 'val', got {split!r}")
    device = resolve_device(device)
    state = load_checkpoint(checkpoint)
    if datasets is None:
        if data is None or not Path(data).exists():
            raise FileNotFoundError(f"preprocessed cache not found: {data}")
        check_cache_fits(data, state["config"]["model"], state["config"]["model_overrides"], what=str(checkpoint))
    if model is None:
        model = model_from_checkpoint(state, checkpoint)
    else:
        model.load_state_dict(state["model"])
    ckpt_io.check_finite_weights(state, checkpoint)
    precision = precision_record(amp, device)
    speedups.fuse_for_inference(model.to(device))  # fixed weights: batch norms folded, trimmed kernels cached
    if datasets is None:
        from hypliloc.data.dataset import LidarPoseDataset

        mods = model_modalities(model)
        datasets = {"train": LidarPoseDataset(data, "train", modalities=mods),
                    split: LidarPoseDataset(data, split, modalities=mods)}
    mismatch = other_data_message(state, checkpoint, datasets[split])
    if mismatch and not other_data:
        raise ValueError(f"{mismatch}; pass --other-data to evaluate it on this data anyway (ground truth from its "
                         f"poses)")
    return Inputs(Path(checkpoint), split, state, model, datasets, device, precision, mismatch)


#: the files an evaluation writes in its ``--out``; metrics.json is written last, so an ``--out`` holding it holds
#: a complete evaluation
EVALUATION_FILES = ("config.toml", "run.json", "predictions.npz", "trajectory.png", "metrics.json")


def claim_out_dir(out_dir: Path, overwrite: bool) -> None:
    """Refuse an ``out_dir`` that holds checkpoints (a training run's directory: its config.toml and run.json would
    be replaced), or a complete evaluation unless ``overwrite``; with ``overwrite`` the earlier evaluation's files
    are removed first (so none of them outlives it, e.g. a trajectory.png under ``--no-plot``)."""
    checkpoints = sorted(p.name for p in out_dir.glob("*.pt"))
    if checkpoints:
        raise FileExistsError(f"{out_dir} holds a training run ({', '.join(checkpoints)}): its config.toml and "
                              f"run.json are not replaced; evaluate into another --out (e.g. {out_dir / 'eval'})")
    if not (out_dir / "metrics.json").exists():
        return
    if not overwrite:
        raise FileExistsError(f"{out_dir} already holds an evaluation (metrics.json): pass --overwrite to replace "
                              f"it, or choose another --out")
    for name in EVALUATION_FILES:
        with runlock.writing(out_dir / name):
            (out_dir / name).unlink(missing_ok=True)


def evaluate(
    checkpoint: str | os.PathLike,
    data: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    split: str = "test",
    batch_size: int = 32,
    device: str = "auto",
    amp: str = "auto",
    plot: bool = True,
    model: nn.Module | None = None,
    datasets: dict | None = None,
    verbose: bool = True,
    other_data: bool = False,
    command: list[str] | None = None,
    progress: bool = False,
    announce_precision: bool = True,
) -> dict:
    """Evaluate ``checkpoint`` on ``split`` of the cache ``data``; write metrics.json (+ trajectory.png,
    predictions.npz) in ``out_dir``; return the metrics dict. ``model`` / ``datasets`` ({"train", split}) replace
    the ones built from the checkpoint and the cache (tests).

    The ground truth and the baseline always come from the cache's own poses; predictions are de-normalised with
    the checkpoint's training statistics. A cache other than the one trained on (another
    :func:`hypliloc.data.preprocess.cache_key`) is refused naming both keys, unless ``other_data``. ``amp``:
    ``"auto"`` (bfloat16 autocast where ``device`` computes it natively, else float32), ``"bf16"`` or ``"none"``;
    the decision is recorded in run.json and, with ``announce_precision``, printed on stderr after the checks
    (:func:`hypliloc.precision.announce`).

    Every input is checked (:func:`load_inputs`) before ``out_dir`` is created or written; the files are then
    written as :func:`write_evaluation` does, replacing those of an earlier evaluation (``hypliloc evaluate``
    refuses that without ``--overwrite``: :func:`claim_out_dir`)."""
    inputs = load_inputs(checkpoint, data, split=split, device=device, amp=amp, model=model, datasets=datasets,
                         other_data=other_data)
    return write_evaluation(inputs, out_dir, batch_size=batch_size, amp=amp, plot=plot, verbose=verbose,
                            other_data=other_data, command=command, progress=progress,
                            announce_precision=announce_precision)


def write_evaluation(inputs: Inputs, out_dir: str | os.PathLike, *, batch_size: int = 32, amp: str = "auto",
                     plot: bool = True, verbose: bool = True, other_data: bool = False,
                     command: list[str] | None = None, progress: bool = False,
                     announce_precision: bool = True) -> dict:
    """Evaluate checked ``inputs`` and write ``out_dir``'s files (arguments as :func:`evaluate`'s), metrics.json
    last and replaced whole, so a failure (a full disk: :class:`hypliloc.runlock.WriteError` naming the file) or a
    kill leaves no metrics.json of this evaluation."""
    split, state, datasets, device = inputs.split, inputs.state, inputs.datasets, inputs.device
    if inputs.mismatch and verbose:
        print(f"note: {inputs.mismatch}; evaluating anyway (--other-data): ground truth and baseline from this data")
    stats = PoseStats.of(state["stats"])
    if announce_precision:
        announce(inputs.precision)
    raw = predict(inputs.model, datasets[split], batch_size=batch_size, device=device,
                  amp=inputs.precision["resolved"], progress=progress)
    truth = ground_truth(datasets[split])
    pred = pose_errors(raw, stats, truth)
    t_train, q_train = ground_truth(datasets["train"])
    result = compute_metrics(pred, t_train, q_train, retrieved=retrieve(datasets["train"], datasets[split]))
    result["heads"] = head_metrics(raw, stats, truth)
    data_id = ckpt_io.data_identity(datasets[split])
    result.update({"split": split, "checkpoint": str(inputs.checkpoint.resolve()), "epoch": int(state["epoch"]),
                   "cache": data_id["cache"], "cache_key": data_id["cache_key"],
                   "trained_on": (state.get("data") or {}).get("cache_key")})

    out_dir = Path(out_dir)
    with runlock.writing(out_dir):
        out_dir.mkdir(parents=True, exist_ok=True)
    with runlock.writing(out_dir / "run.json"):
        write_run_json(out_dir, run_record(command, device, data_id["cache"], {
            "evaluate": {"checkpoint": result["checkpoint"], "split": split, "batch_size": batch_size, "amp": amp,
                         "other_data": other_data},
            "train": state["config"]}))
        record_precision(out_dir, inputs.precision)
    with runlock.writing(out_dir / "predictions.npz"):
        np.savez(
            out_dir / "predictions.npz",
            **{k: pred[k] for k in ("t_pred_m", "t_gt_m", "q_pred", "q_gt", "t_err", "r_err", "run")},
        )
    if plot:
        from hypliloc.plots import trajectory_figure

        with runlock.writing(out_dir / "trajectory.png"):
            trajectory_figure(pred["t_gt_m"], pred["t_pred_m"], pred["t_err"], pred["run"],
                              out_dir / "trajectory.png", z_up=bool(getattr(datasets[split], "z_up", False)))
    with runlock.writing(out_dir / "metrics.json"):
        atomic.write_text(out_dir / "metrics.json", json.dumps(result, indent=2) + "\n")
    if verbose:
        print(M.metrics_markdown(result))
        print()
        print("Outlier filter (supplement): predictions farther than the threshold from every training pose dropped")
        print(M.outlier_markdown(result["outlier_filter"]["rows"]))
        heads = ", ".join(f"{n} {h['t_mean']:.2f} m / {h['r_mean']:.2f} deg" for n, h in result["heads"].items())
        print(f"\nEvery head (mean over runs; the fused one is the answer): {heads}")
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="a best.pt / last.pt written by `hypliloc train`")
    parser.add_argument("--data", required=True, help="the preprocessed cache the model was trained on")
    parser.add_argument("--out", required=True, help="directory for metrics.json, trajectory.png, predictions.npz")
    parser.add_argument("--split", default="test", choices=("test", "val"), help="runs to evaluate (default: test)")
    parser.add_argument("--batch-size", type=int, default=32, help="evaluation batch size (default: 32)")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"),
                        help="torch device; auto: cuda when available (default: auto, as hypliloc train)")
    parser.add_argument("--amp", default="auto", choices=AMP_MODES,
                        help="bfloat16 autocast in the forward pass: auto (where the device computes bfloat16 "
                             "natively, else float32), bf16 or none (float32) (default: auto)")
    parser.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    parser.add_argument("--overwrite", action="store_true", help="replace an evaluation already in OUT")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--other-data",
        action="store_true",
        help="evaluate on a cache other than the one the checkpoint was trained on (ground truth from its poses)",
    )


def run(args: argparse.Namespace) -> int:
    """``hypliloc evaluate``: every input checked (:func:`load_inputs`) before ``--out`` is created; then, holding
    its lock, an earlier evaluation there is refused without ``--overwrite`` (:func:`claim_out_dir`), the flags
    are written to config.toml and the evaluation's files after it."""
    from hypliloc import tomlwriter

    inputs = load_inputs(args.checkpoint, args.data, split=args.split, device=args.device, amp=args.amp,
                         other_data=args.other_data)
    with runlock.hold(args.out, "hypliloc evaluate"):  # one writer per --out (its .lock)
        claim_out_dir(Path(args.out), args.overwrite)
        skip = ("command", "argv", "config", "debug", "overwrite")  # overwrite: what this run did, not a setting
        resolved = {k: v for k, v in vars(args).items() if k not in skip}
        with runlock.writing(Path(args.out) / "config.toml"):
            tomlwriter.write(Path(args.out) / "config.toml", {"evaluate": resolved})
        write_evaluation(inputs, args.out, batch_size=args.batch_size, amp=args.amp, plot=not args.no_plot,
                         other_data=args.other_data, command=getattr(args, "argv", None),
                         progress=not args.no_progress)
    return 0
