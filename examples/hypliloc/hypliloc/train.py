"""``hypliloc train``: the training loop (single process or torchrun DDP), validation, checkpoints, resume.

One epoch = one pass over the training split in an order fixed by ``(seed, epoch)`` alone (a
``DistributedSampler`` seeded with ``seed`` and ``set_epoch(epoch)``; with one process it is the same sampler with
one replica), so a resumed run sees exactly the batches an uninterrupted one would. After every ``eval_every``
epochs (and the last) rank 0 evaluates on the *validation* split (never the test runs) and keeps ``best.pt`` by the
validation mean translation error. The output directory holds::

    config.json   the TrainConfig of the run (its preprocess as the cache was made:
                  :func:`hypliloc.prepare.fit_to_cache`)
    config.toml   the same, with the cache, as a file for ``--config`` (hypliloc.configfile)
    run.json      provenance: command line, git commit, versions, device, data and cache key, resolved configs
                  (hypliloc.provenance), the autocast precision decided, plus one entry per resume
    log.jsonl     one JSON object per epoch: train loss terms, samples/s, lr, validation errors
    learning_curve.png  validation errors per validated epoch and the training loss (after every validation)
    steps.csv     one row per optimiser step: loss terms, lr, samples/s (hypliloc.scalars)
    epochs.csv    log.jsonl flattened to scalar columns; tb/ holds the same as TensorBoard events when installed
    last.pt       everything a resume needs, after the latest epoch or at the step a Ctrl-C stopped
                  (see hypliloc.checkpoint for the layout)
    best.pt       weights, configs and data identity of the epoch with the lowest validation mean translation
                  error (no optimizer state)
    epoch-NNNN.pt with --keep-last K, resumable copies of the latest K epochs
    .lock         while the run writes: its pid, host, start and command (hypliloc.runlock; one writer at a time)

A write that fails (a full disk) ends the run with :class:`hypliloc.runlock.WriteError` naming the file, and leaves
a directory that ``--resume`` continues or a fresh start reuses (:func:`save_epoch`, :mod:`hypliloc.rundir`).

One line per epoch (loss, samples/s, validation errors, ETA) goes to stderr whether or not progress bars are shown.
A training split smaller than ``batch_size`` trains with full batches of its size (rounded down to a multiple of
the process count; :func:`effective_batch_size`), said on stderr and recorded in run.json.

Precision: ``amp="auto"`` is decided in :func:`setup` before the model is built, for the device the run uses
(:mod:`hypliloc.precision`: bfloat16 autocast where that device computes bfloat16 natively, float32 elsewhere).
Rank 0 prints the decision and its reason once (with a warning for ``amp="bf16"`` where bfloat16 is emulated) and
records it in run.json (``"precision"``); every process computes in rank 0's precision. config.json keeps what was
asked for (``"auto"``), so a resume decides again on the machine it runs on (recorded in its ``"resumes"`` entry).

Optimisation (paper Sec. 4.1): Adam on the network *and* the loss's learnable weights ``s_x, s_q``, weight decay
``weight_decay`` on all of them, StepLR / cosine / constant learning rate stepped per epoch. ``batch_size`` is the
global batch: with ``W`` processes each one loads ``batch_size / W`` samples per step.

Multi-process: ``torchrun --nproc_per_node=2 -m hypliloc.train ...`` (environment variables ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` detected; backend gloo on CPU, nccl on CUDA), or on one machine ``processes=N``
(``--processes N``), which spawns the N processes itself (:mod:`hypliloc.launch`); only rank 0 writes files.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler
from tqdm import tqdm

from hypliloc import checkpoint as ckpt_io
from hypliloc import provenance, rundir, runlock
from hypliloc.config import TrainConfig, add_config_arguments, config_from_args, parse_key_values
from hypliloc.data.dataset import PoseStats
from hypliloc.distributed import DistInfo, env_local_rank, env_world_size, resolve_device, setup_distributed
from hypliloc.inputs import batch_to, model_inputs, model_modalities
from hypliloc.precision import announce, precision_record
from hypliloc.prepare import check_preprocess_given, fit_to_cache, prepare_data_once
from hypliloc.samplers import SkipSampler, WeightedShardSampler, epoch_generator, turn_weights
from hypliloc.scalars import ScalarLog

#: TrainConfig fields that may differ between a run and its --resume (they do not change what is computed)
RESUMABLE_CHANGES = frozenset({"epochs", "device", "eval_batch_size"})


class NonFiniteLossError(FloatingPointError):
    """A NaN/Inf loss (or gradient norm) was met with ``nonfinite="raise"``."""


# ---------------------------------------------------------------------------------------------------------------
# model + loss as one module, so DDP synchronises the loss's learnable weights too


class TrainStep(nn.Module):
    """``(batch) -> (loss, logs)``: the network's forward and the pose loss, under optional bf16 autocast.

    ``batch`` holds ``points: (B, N, 3)``, ``image: (B, C, H, W)`` (optional ``bev``), targets ``t, q: (B, 3)``.
    The loss is computed in float32 on float32 copies of the outputs. ``amp`` is a decided mode, ``"bf16"`` or
    ``"none"`` (``"auto"`` is resolved first: :func:`hypliloc.precision.resolve_amp`).
    """

    def __init__(self, model: nn.Module, loss_fn: nn.Module, amp: str = "none"):
        if amp not in ("none", "bf16"):
            raise ValueError(f"TrainStep needs amp 'none' or 'bf16', got {amp!r} (resolve 'auto' first)")
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn
        self.amp = amp

    def forward(self, points, image, bev, t, q):
        with torch.autocast(t.device.type, dtype=torch.bfloat16, enabled=self.amp == "bf16"):
            out = self.model(points, image, bev=bev)
        out = _to_float(out)
        return self.loss_fn(out, t, q)


def _to_float(x):
    if isinstance(x, torch.Tensor):
        return x.float()
    if isinstance(x, dict):
        return {k: _to_float(v) for k, v in x.items()}
    return x


def build_model_from_config(config: TrainConfig) -> nn.Module:
    """The network ``config`` trains: ``build_model(config.model, **config.model_overrides)`` with its fast kernels
    (:meth:`hypliloc.model.HypLiLoc.use_fast_kernels`: the same function, faster on the CPU)."""
    from hypliloc.model import build_model

    return build_model(config.model, **config.model_overrides).use_fast_kernels()


def check_centroids(config: TrainConfig) -> None:
    """Refuse a model whose SA layers take the first K points as centroids while training shuffles the points.

    ``sampling="prefix"`` equals farthest point sampling only on points stored in farthest-point order and left in
    that order; the training augmentation (``augment``) permutes each scan's points, so prefix centroids would be a
    new random set at every step, with which the 3D branch cannot fit even 64 training scans
    (docs/runs/point-branch/fit-64.json).

    Raises:
        ValueError: the model (``config.model`` with ``config.model_overrides``) has a 3D branch with
            ``sampling="prefix"`` and ``config.augment`` is on; or its overrides are invalid. A preset that is not
            in ``MODEL_PRESETS`` is left to the code that builds the model.
    """
    from hypliloc.model import MODEL_PRESETS, get_config

    if config.model not in MODEL_PRESETS:
        return  # not a network this function knows how to read (building it names the preset)
    model = get_config(config.model, **config.model_overrides)
    if config.augment and model.use_3d and model.sampling == "prefix":
        raise ValueError(
            "model sampling='prefix' takes the first K points as centroids, but training shuffles each scan's points "
            "(augment=True), so they would be a new random set every step and the 3D branch cannot fit its scans "
            "(docs/runs/point-branch/fit-64.json): train with sampling='fps' (prefix gives the same centroids at "
            "inference on an FPS-ordered cache)")


def build_loss_from_config(config: TrainConfig) -> nn.Module:
    from hypliloc.loss import PoseLoss

    return PoseLoss(sx_init=config.sx_init, sq_init=config.sq_init, antipodal=config.antipodal_rotation)


def load_datasets(cache_dir: str | os.PathLike, config: TrainConfig, modalities=None) -> dict[str, Dataset]:
    """The ``train`` (augmented per config) and ``val`` splits of a preprocessed cache."""
    from hypliloc.data.dataset import LidarPoseDataset

    cache_dir = Path(cache_dir)
    if not cache_dir.exists():
        raise FileNotFoundError(f"preprocessed cache not found: {cache_dir}")
    kw = {} if modalities is None else {"modalities": modalities}
    return {
        "train": LidarPoseDataset(
            cache_dir, "train", augment=config.augment, yaw_jitter_deg=config.yaw_jitter_deg,
            view_shift_m=config.view_shift_m, **kw
        ),
        "val": LidarPoseDataset(cache_dir, "val", augment=False, **kw),
    }


def pose_stats(dataset) -> PoseStats:
    """The target normalisation of a training split (``dataset.stats``: a ``PoseStats`` or the dict form that
    ``PoseStats.of`` reads)."""
    return PoseStats.of(dataset.stats)


def make_optimizer(params, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam (paper Sec. 4.1) in its fused form: one kernel over all the parameters per step, the same update as
    the per-parameter loop up to float rounding (the tiny preset's optimiser step: see docs/hypliloc.md, "Where the
    training step's time goes")."""
    return torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay, fused=True)


def make_scheduler(optimizer, config: TrainConfig):
    if config.schedule == "step":
        return torch.optim.lr_scheduler.StepLR(optimizer, step_size=config.step_size, gamma=config.gamma)
    if config.schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=config.epochs)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: 1.0)


def _all_finite(module: nn.Module) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in module.parameters())


def _diff_config(saved: dict, current: dict) -> list[str]:
    return sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))


# ---------------------------------------------------------------------------------------------------------------
# the loop: setup, train_one_epoch, validate, save


@dataclass
class Run:
    """Everything one training process holds between epochs (built by :func:`setup`).

    ``step_module`` is the network and the loss (:class:`TrainStep`) on ``device``; ``net`` the same wrapped in
    DistributedDataParallel when there are several processes. ``batch_size`` is the global batch and
    ``per_rank_batch`` this process's share. ``start_epoch``, ``start_batch``, ``partial``: where a resumed run
    continues (0, 0, None for a fresh one); ``global_step`` and ``best`` change as it trains.
    """

    config: TrainConfig
    out_dir: Path
    device: torch.device
    info: DistInfo
    step_module: TrainStep
    net: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: object
    sampler: torch.utils.data.Sampler
    train_ds: Dataset
    val_ds: Dataset | None
    stats: PoseStats
    identity: dict
    validate: Callable
    batch_size: int
    per_rank_batch: int
    start_epoch: int = 0
    start_batch: int = 0
    partial: dict | None = None
    global_step: int = 0
    best: dict = None
    scalars: ScalarLog | None = None

    @property
    def last_path(self) -> Path:
        return self.out_dir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.out_dir / "best.pt"

    @property
    def log_path(self) -> Path:
        return self.out_dir / "log.jsonl"

    def state(self, epochs_done: int, batch: int = 0, partial: dict | None = None, full: bool = True,
              record: dict | None = None) -> dict:
        """The checkpoint of this run after ``epochs_done`` epochs (and ``batch`` batches of the next):
        resumable (``full``, with that epoch's log ``record`` when given) or weights only (best.pt); layout in
        :mod:`hypliloc.checkpoint`."""
        resumable = {"optimizer": self.optimizer, "scheduler": self.scheduler, "batch": batch, "partial": partial,
                     "record": record}
        return ckpt_io.training_state(
            epoch=epochs_done, step=self.global_step, config=self.config.to_dict(), model=self.step_module.model,
            loss=self.step_module.loss_fn, best=self.best, stats=self.stats.to_state(), data=self.identity,
            **(resumable if full else {}))


@dataclass
class EpochResult:
    """What :func:`train_one_epoch` leaves: the summed loss terms of ``n_batches`` optimiser steps, the batches
    ``skipped`` as non-finite, the time the epoch started (``t0``, ``time.perf_counter``; earlier by the time a
    resumed part already took), whether a Ctrl-C ``stopped`` it, and after how many of its batches (``batches``)."""

    sums: dict
    n_batches: int
    skipped: int
    t0: float
    stopped: bool
    batches: int


def train(
    config: TrainConfig,
    data: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    resume: bool = False,
    model: nn.Module | None = None,
    loss_fn: nn.Module | None = None,
    datasets: dict[str, Dataset] | None = None,
    validate: Callable | None = None,
    progress: bool = True,
    stop_after: int | None = None,
    overwrite: bool = False,
    keep_last: int = 0,
    command: list[str] | None = None,
    lock: bool = True,
) -> dict:
    """Train per ``config`` on the preprocessed cache ``data`` and write ``out_dir`` (see the module docstring).

    ``model``, ``loss_fn``, ``datasets`` ({"train", "val"}) replace the defaults built from the config (tests use
    small fakes). ``validate(model, dataset, stats, config, device) -> dict`` with at least ``t_mean`` replaces
    :func:`hypliloc.evaluate.validate`. ``stop_after`` ends the run after that many epochs in total, as an
    interruption would (for resume tests). A directory that already holds a run is refused unless ``resume``
    (continue it, on the same data: :func:`check_resume`) or ``overwrite`` (its run files are removed first).
    ``keep_last``: also keep ``epoch-NNNN.pt`` (resumable) for the latest ``keep_last`` epochs. ``command``: the
    command line recorded in run.json and printed as the way to resume after Ctrl-C (default: the command as typed, ``hypliloc.provenance.typed_command``).
    Ctrl-C (SIGINT) finishes the step in progress, writes ``last.pt`` at that step and returns with
    ``"interrupted": True``; a second Ctrl-C stops at once. Returns ``{"epoch", "best", "out_dir", "last",
    "best_path", "interrupted"}``, ``last`` and ``best_path`` None when that file is not there (a run stopped before
    its first validation has no best.pt).

    On a cache ``data`` (no ``datasets``), the cache is checked to fit the model and ``config.preprocess`` becomes
    the cache's settings (:func:`hypliloc.prepare.fit_to_cache`) before any process starts, so config.json and
    config.toml record what the run trains on.

    ``lock``: hold ``out_dir``'s lock (:func:`hypliloc.runlock.hold`) while training, taken by rank 0 on behalf of
    every rank (False: the caller holds it, as the parent of :mod:`hypliloc.launch`'s processes does). A directory
    another live process writes is refused (:class:`hypliloc.runlock.RunDirLocked`).
    """
    out_dir = Path(out_dir)
    if keep_last < 0:
        raise ValueError(f"keep_last must be >= 0, got {keep_last}")
    if model is None:
        check_centroids(config)
    if datasets is None:
        config = fit_to_cache(config, data)
    if config.processes > 1 and env_world_size() <= 1:
        if any(x is not None for x in (model, loss_fn, datasets, validate)):
            raise ValueError("processes > 1 starts new processes, which build the model, loss and data from the "
                             "configuration: pass no model, loss_fn, datasets or validate (or use processes=1)")
        if config.batch_size % config.processes:
            raise ValueError(f"batch_size={config.batch_size} is not divisible by processes={config.processes}")
        from hypliloc.launch import launch_local

        with runlock.hold(out_dir, "hypliloc train"):  # the spawned ranks write under this process's lock
            return launch_local(config.processes, train, dict(
                config=config, data=data, out_dir=out_dir, resume=resume, progress=progress, stop_after=stop_after,
                overwrite=overwrite, keep_last=keep_last, command=list(provenance.typed_command() if command is None else command),
                lock=False))
    with contextlib.ExitStack() as held:
        if lock and (env_world_size() <= 1 or int(os.environ.get("RANK", "0")) == 0):
            held.enter_context(runlock.hold(out_dir, "hypliloc train"))
        return _train(config, data, out_dir, resume=resume, model=model, loss_fn=loss_fn, datasets=datasets,
                      validate=validate, progress=progress, stop_after=stop_after, overwrite=overwrite,
                      keep_last=keep_last, command=command)


def _train(config: TrainConfig, data, out_dir: Path, *, resume, model, loss_fn, datasets, validate, progress,
           stop_after, overwrite, keep_last, command) -> dict:
    """:func:`train` in this process, its lock held."""
    run = setup(config, data, out_dir, resume=resume, model=model, loss_fn=loss_fn, datasets=datasets,
                validate=validate, overwrite=overwrite, keep_last=keep_last, command=command)
    info = run.info
    end_epoch = config.epochs if stop_after is None else min(config.epochs, stop_after)
    run_start = time.perf_counter()
    interrupted = False
    stop = _StopFlag(announce=info.is_main)
    try:
        for epoch in range(run.start_epoch, end_epoch):
            result = train_one_epoch(run, epoch, stop, progress)
            if result.stopped:
                interrupted = True
                if info.is_main:
                    part = {"sums": result.sums, "n_batches": result.n_batches, "skipped": result.skipped,
                            "elapsed": time.perf_counter() - result.t0}
                    ckpt_io.atomic_save(run.state(epoch, result.batches, part), run.last_path)
                    print(rundir.resume_hint(command, run.last_path, epoch, result.batches, run.global_step),
                          file=sys.stderr, flush=True)
                break
            run.scheduler.step()
            record = epoch_record(run, epoch, result)
            improved = validate_epoch(run, epoch, record)
            if info.is_main:
                save_epoch(run, epoch, record, improved, keep_last)
                done = epoch + 1 - run.start_epoch
                eta = (time.perf_counter() - run_start) / done * (end_epoch - epoch - 1)
                print(rundir.epoch_summary(record, config.epochs, eta), file=sys.stderr, flush=True)
            if info.enabled:
                dist.barrier()
    finally:
        stop.restore()
        if info.is_main:
            run.scalars.close()
    return {
        "epoch": epoch if interrupted else end_epoch,
        "best": run.best,
        "out_dir": str(out_dir),
        "last": str(run.last_path) if run.last_path.is_file() else None,
        "best_path": str(run.best_path) if run.best_path.is_file() else None,
        "interrupted": interrupted,
    }


def setup(config: TrainConfig, data, out_dir: Path, *, resume: bool, model, loss_fn, datasets, validate,
          overwrite: bool, keep_last: int, command) -> Run:
    """Device and process group, the seeds, the precision (``config.amp`` decided for this device before the model
    is built; rank 0's is used by every process), the data, model, loss, optimiser and scheduler (restored from
    ``last.pt`` on ``resume``), the start-up files of the run directory and the precision line (rank 0) and the
    epoch sampler."""
    if config.threads:
        torch.set_num_threads(config.threads)
    device = resolve_device(config.device, env_local_rank())
    info = setup_distributed(device)
    if config.batch_size % info.world_size:
        raise ValueError(f"batch_size={config.batch_size} is not divisible by the {info.world_size} processes")
    if not resume and info.is_main:
        rundir.claim_run_dir(out_dir, overwrite)

    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)

    precision = precision_record(config.amp, device)
    if info.enabled:  # one precision for all: the one rank 0 prints and records
        box = [precision]
        dist.broadcast_object_list(box, src=0)
        precision = box[0]
    if model is None:
        model = build_model_from_config(config)
    if loss_fn is None:
        loss_fn = build_loss_from_config(config)
    if datasets is None:
        datasets = load_datasets(data, config, modalities=model_modalities(model))
    train_ds = datasets["train"]
    batch_size = effective_batch_size(len(train_ds), config.batch_size, info.world_size)
    if batch_size < config.batch_size and info.is_main:
        print(f"note: the training split has {len(train_ds)} samples, fewer than batch_size={config.batch_size}: "
              f"batches of {batch_size} this run", file=sys.stderr, flush=True)
    stats = pose_stats(train_ds)
    if validate is None:
        from hypliloc.evaluate import validate

    step_module = TrainStep(model, loss_fn, amp=precision["resolved"]).to(device)
    optimizer = make_optimizer(step_module.parameters(), config)
    scheduler = make_scheduler(optimizer, config)
    run = Run(config=config, out_dir=out_dir, device=device, info=info, step_module=step_module, net=step_module,
              optimizer=optimizer, scheduler=scheduler, sampler=None, train_ds=train_ds, val_ds=datasets.get("val"),
              stats=stats, identity=ckpt_io.data_identity(train_ds), validate=validate, batch_size=batch_size,
              per_rank_batch=batch_size // info.world_size, best={})
    if resume:
        state = ckpt_io.load_checkpoint(run.last_path)
        check_resume(state, config, run.last_path, train_ds, stats)
        point = ckpt_io.restore_training_state(state, model=step_module.model, loss=step_module.loss_fn,
                                               optimizer=optimizer, scheduler=scheduler)
        run.start_epoch, run.global_step, run.best = point.epoch, point.step, point.best
        run.start_batch, run.partial = point.batch, point.partial
        if info.is_main:
            where = f"epoch {point.epoch + 1}, batch {point.batch + 1}" if point.batch else f"epoch {point.epoch + 1}"
            print(f"resuming {run.last_path}: {point.epoch} of {config.epochs} epochs done"
                  + (f" and {point.batch} batches of the next" if point.batch else "")
                  + f", step {point.step}; continuing at {where}", file=sys.stderr, flush=True)

    if info.is_main:
        announce(precision)  # after every check, so a user error stays the only line
        with runlock.writing(out_dir):
            out_dir.mkdir(parents=True, exist_ok=True)
        rundir.write_text_atomic(out_dir / "config.json", json.dumps(config.to_dict(), indent=2) + "\n")
        rundir.write_resolved_config(out_dir, config, data)
        resumed = {"epoch": run.start_epoch, "batch": run.start_batch, "step": run.global_step} if resume else None
        rundir.write_provenance(out_dir, config, command, device, run.identity["cache"], batch_size,
                                info.world_size, resumed=resumed, precision=precision)
        logged = rundir.truncate_log(run.log_path, run.start_epoch)
        for name in ("steps.csv", "epochs.csv"):
            rundir.drop_torn_tail(out_dir / name)
        with runlock.writing(out_dir / "steps.csv", out_dir / "epochs.csv"):
            run.scalars = ScalarLog(out_dir, resume_step=run.global_step, resume_epoch=run.start_epoch)
        if resume:
            complete_resumed_epoch(run, state, logged, keep_last)

    if info.enabled:
        run.net = nn.parallel.DistributedDataParallel(
            step_module, device_ids=[device.index] if device.type == "cuda" else None
        )
    if config.turn_weight == 1:
        run.sampler = DistributedSampler(
            train_ds, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=config.seed, drop_last=True
        )
    else:
        run.sampler = WeightedShardSampler(
            turn_weights(train_ds.heading_rates(), config.turn_weight), info.world_size, info.rank, config.seed
        )
    return run


def train_one_epoch(run: Run, epoch: int, stop: "_StopFlag", progress: bool) -> EpochResult:
    """One pass over epoch ``epoch``'s batches (after those a resumed run already trained), until its end or a
    Ctrl-C; every step is logged to ``steps.csv`` by rank 0. A non-finite loss or gradient norm raises or skips
    the batch (:func:`non_finite`)."""
    config, info, device = run.config, run.info, run.device
    run.sampler.set_epoch(epoch)
    skip = run.start_batch if epoch == run.start_epoch else 0
    loader = DataLoader(
        run.train_ds,
        batch_size=run.per_rank_batch,
        sampler=SkipSampler(run.sampler, skip * run.per_rank_batch),
        num_workers=config.num_workers,
        drop_last=True,
        generator=epoch_generator(config.seed, epoch),
        pin_memory=device.type == "cuda",
    )
    run.net.train()
    carried = run.partial if (epoch == run.start_epoch and run.partial) else {}
    t0 = time.perf_counter() - float(carried.get("elapsed", 0.0))
    sums: dict[str, float] = dict(carried.get("sums", {}))
    n_batches, skipped = int(carried.get("n_batches", 0)), int(carried.get("skipped", 0))
    bar = tqdm(
        loader,
        desc=f"epoch {epoch + 1}/{config.epochs}",
        unit="batch",
        disable=not (progress and info.is_main),
        dynamic_ncols=True,
        leave=False,
    )
    i, stop_now = skip - 1, False
    for i, batch in enumerate(bar, start=skip):
        t_step = time.perf_counter()
        batch = batch_to(batch, device)
        loss, logs = run.net(*model_inputs(batch), batch["t"], batch["q"])
        # every rank takes the same decisions: finite loss (min of 1/0) and stop (max, as min of -flag)
        flags = torch.tensor([float(torch.isfinite(loss.detach())), -float(stop.set)], device=device)
        if info.enabled:
            dist.all_reduce(flags, op=dist.ReduceOp.MIN)
        stop_now = bool(flags[1] < 0)
        finite = bool(flags[0] > 0)
        if finite:
            run.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                norm = nn.utils.clip_grad_norm_(run.step_module.parameters(), config.grad_clip)
                finite = bool(torch.isfinite(norm))
                what = "gradient norm"
        else:
            what = f"loss ({loss.item()})"
        if not finite:
            skipped += 1
            non_finite(config.nonfinite, f"non-finite {what} at epoch {epoch + 1}, batch {i}, global step "
                       f"{run.global_step}", bar, skipped)
            run.optimizer.zero_grad(set_to_none=True)
            if stop_now:
                break
            continue
        run.optimizer.step()
        run.global_step += 1
        n_batches += 1
        logs = {"loss": float(loss.detach()), **logs}
        for k, v in logs.items():
            sums[k] = sums.get(k, 0.0) + float(v)
        elapsed = time.perf_counter() - t0
        if info.is_main:
            with runlock.writing(run.out_dir / "steps.csv"):
                run.scalars.step({"step": run.global_step, "epoch": epoch + 1, "batch": i + 1, **logs,
                                  "lr": run.optimizer.param_groups[0]["lr"],
                                  "samples_per_s": run.batch_size / max(time.perf_counter() - t_step, 1e-9)})
        bar.set_postfix(
            loss=f"{sums['loss'] / n_batches:.4f}",
            samples_s=f"{n_batches * run.batch_size / max(elapsed, 1e-9):.1f}",
        )
        if stop_now:
            break
    bar.close()
    return EpochResult(sums, n_batches, skipped, t0, stop_now, i + 1)


def non_finite(policy: str, message: str, bar, skipped: int) -> None:
    """A NaN/Inf loss or gradient norm (``message`` says which, and where): raise :class:`NonFiniteLossError`
    under ``policy="raise"``; under ``"skip"`` write a warning (the batch is the ``skipped``-th skipped)."""
    if policy == "raise":
        raise NonFiniteLossError(message)
    bar.write(f"warning: {message}: batch skipped ({skipped})")


def epoch_record(run: Run, epoch: int, result: EpochResult) -> dict:
    """log.jsonl's object of a finished epoch (its validation added by :func:`validate_epoch`).

    Raises:
        NonFiniteLossError: the weights hold a NaN/Inf (nothing is saved then).
    """
    epoch_time = time.perf_counter() - result.t0
    if not _all_finite(run.step_module):
        raise NonFiniteLossError(f"non-finite weights after epoch {epoch + 1}: no checkpoint written")
    return {
        "epoch": epoch + 1,
        "step": run.global_step,
        "lr": run.optimizer.param_groups[0]["lr"],
        "train": {k: v / max(result.n_batches, 1) for k, v in result.sums.items()},
        "skipped_batches": result.skipped,
        "samples_per_s": result.n_batches * run.batch_size / max(epoch_time, 1e-9),
        "epoch_time_s": epoch_time,
    }


def validate_epoch(run: Run, epoch: int, record: dict) -> bool:
    """After every ``eval_every`` epochs and the last: rank 0 validates (``record["val"]``) and updates
    ``run.best`` by the validation mean translation error, which every rank then receives. Returns whether this
    epoch is the new best."""
    config = run.config
    do_eval = run.val_ds is not None and ((epoch + 1) % config.eval_every == 0 or epoch + 1 == config.epochs)
    improved = False
    if do_eval and run.info.is_main:
        run.step_module.eval()
        val = run.validate(run.step_module.model, run.val_ds, run.stats, config, run.device)
        record["val"] = val
        if not run.best or val["t_mean"] < run.best["t_mean"]:
            run.best = {"epoch": epoch + 1, "t_mean": float(val["t_mean"])}
            improved = True
    if run.info.enabled:
        box = [run.best]
        dist.broadcast_object_list(box, src=0)
        run.best = box[0]
    return improved


def save_epoch(run: Run, epoch: int, record: dict, improved: bool, keep_last: int) -> None:
    """Rank 0 after epoch ``epoch``: last.pt (with the epoch's log record), best.pt when it ``improved``, the log
    line, the epoch scalars, the kept epoch copies and (after a validation) the learning curve, in this order.

    last.pt is the point a resume continues from: a write that fails before it leaves the previous epoch's
    last.pt, and one after it is completed by the resume from last.pt (:func:`complete_resumed_epoch`). Each
    failure raises :class:`hypliloc.runlock.WriteError` naming its file."""
    ckpt_io.atomic_save(run.state(epoch + 1, record=record), run.last_path)
    if improved:
        ckpt_io.atomic_save(run.state(epoch + 1, full=False), run.best_path)
    rundir.append_line(run.log_path, json.dumps(record))
    with runlock.writing(run.out_dir / "epochs.csv"):
        run.scalars.epoch(record)
    rundir.keep_epoch_copies(run.out_dir, run.last_path, epoch + 1, keep_last)
    if "val" in record:
        rundir.write_learning_curve(run.log_path, run.out_dir / "learning_curve.png")


def complete_resumed_epoch(run: Run, state: dict, logged: list[dict], keep_last: int) -> None:
    """On resume (rank 0): write what :func:`save_epoch` had not written after ``state`` (last.pt) when a write
    failed or the process ended there: best.pt when last.pt's epoch is the best one and best.pt is not of that
    epoch; that epoch's log line when the log (``logged``, as kept) stops before it; the epochs.csv rows of logged
    epochs after its last row; with ``keep_last``, the epoch copy of last.pt's epoch when it is missing
    (:func:`hypliloc.rundir.keep_epoch_copies`); and the learning curve (redrawn). Each of the first four done is
    said on stderr."""
    epoch, best = int(state["epoch"]), state.get("best") or {}
    if state.get("batch", 0) == 0 and best.get("epoch") == epoch and epoch > 0:
        try:
            have = ckpt_io.load_checkpoint(run.best_path).get("epoch")
        except (OSError, ValueError):
            have = None
        if have != epoch:
            weights = {k: v for k, v in state.items() if k not in ckpt_io.RESUME_ONLY}
            ckpt_io.atomic_save(weights, run.best_path)
            print(f"note: {run.best_path} written from {run.last_path} (epoch {epoch}, the best; the run had "
                  f"stopped before writing it)", file=sys.stderr, flush=True)
    record = state.get("record")
    if record and (not logged or logged[-1]["epoch"] < epoch):
        logged = [*logged, json.loads(record)]
        rundir.append_line(run.log_path, json.dumps(logged[-1]))
        print(f"note: the log line of epoch {epoch} written from {run.last_path} (the run had stopped before "
              f"writing it)", file=sys.stderr, flush=True)
    in_csv = rundir.last_value(run.out_dir / "epochs.csv", "epoch")
    missing = [r for r in logged if r["epoch"] > in_csv]
    with runlock.writing(run.out_dir / "epochs.csv"):
        for r in missing:
            run.scalars.epoch(r)
    if missing:
        print(f"note: epochs.csv completed from log.jsonl (epochs {', '.join(str(r['epoch']) for r in missing)})",
              file=sys.stderr, flush=True)
    copy = rundir.epoch_copy(run.out_dir, epoch)
    if keep_last > 0 and state.get("batch", 0) == 0 and epoch > 0 and not copy.exists():
        rundir.keep_epoch_copies(run.out_dir, run.last_path, epoch, keep_last)
        print(f"note: {copy} written from {run.last_path} (the run had stopped before writing it)", file=sys.stderr,
              flush=True)
    if any("val" in r for r in logged):
        rundir.write_learning_curve(run.log_path, run.out_dir / "learning_curve.png")


def effective_batch_size(n_train: int, batch_size: int, world_size: int) -> int:
    """The global batch a run uses: ``batch_size``, or when the training split holds fewer samples, the largest
    multiple of ``world_size`` not above ``n_train`` (so a tiny dataset still trains, every batch full); an error
    when even one sample per process is not there."""
    if n_train >= batch_size:
        return batch_size
    reduced = (n_train // world_size) * world_size
    if reduced < world_size:
        raise ValueError(f"the training split has {n_train} samples, fewer than one per process ({world_size})")
    return reduced


class _StopFlag:
    """SIGINT (Ctrl-C) sets ``.set`` instead of raising, so the loop stops between steps with consistent weights;
    a second SIGINT raises KeyboardInterrupt at once. Installed only in the main thread; forked loader workers
    inherit it and ignore the signal (the main process ends them). ``restore()`` puts the previous handler back.
    ``announce``: print the notice of the first SIGINT (rank 0 alone, so a run of several processes, which all
    receive a terminal's Ctrl-C, prints it once)."""

    def __init__(self, announce: bool = True):
        import signal
        import threading

        self.set, self._signal, self._previous, self._pid = False, signal, None, os.getpid()
        self._announce = announce
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        if os.getpid() != self._pid:  # a forked loader worker (a terminal's Ctrl-C reaches it too): keep serving
            return
        if self.set:
            raise KeyboardInterrupt
        self.set = True
        if self._announce:
            print("\nCtrl-C: stopping after this step (again to stop at once)", file=sys.stderr, flush=True)

    def restore(self) -> None:
        if self._previous is not None:
            self._signal.signal(self._signal.SIGINT, self._previous)
            self._previous = None


def check_resume(state: dict, config: TrainConfig, last_path: Path, train_ds, stats: PoseStats) -> None:
    """Refuse a resume that would not continue the same run: other configuration fields (beyond
    ``RESUMABLE_CHANGES``), other data (another cache key, or other target statistics), or a change of
    ``epochs`` under the cosine schedule."""
    changed = [k for k in _diff_config(state["config"], config.to_dict()) if k not in RESUMABLE_CHANGES]
    if changed:
        raise ValueError(f"--resume with a different configuration: fields {changed} differ from {last_path}")
    mismatch = ckpt_io.other_data_message(state, last_path, train_ds)
    if mismatch:
        raise ValueError(f"--resume on other data: {mismatch}; resume with the same --data, or start a new --out")
    saved = state.get("stats")
    if saved is not None and not PoseStats.of(saved).same_as(stats):
        saved = PoseStats.of(saved)
        raise ValueError(
            f"--resume on other data: {last_path} was trained with translation mean {saved.mean.tolist()} / "
            f"std {saved.std.tolist()} / rotation reference {saved.rotation_ref.tolist()}, the data given has "
            f"{stats.mean.tolist()} / {stats.std.tolist()} / {stats.rotation_ref.tolist()}"
        )
    if config.schedule == "cosine" and state["config"]["epochs"] != config.epochs:
        raise ValueError(f"cannot change epochs ({state['config']['epochs']} -> {config.epochs}) with the cosine schedule")


# ---------------------------------------------------------------------------------------------------------------
# CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hypliloc.data.registry import DATASETS

    parser.add_argument("--data", help="preprocessed cache directory (from `hypliloc preprocess`)")
    parser.add_argument(
        "--dataset",
        choices=sorted(DATASETS),
        help="preprocess this raw dataset first (with --root); the cache is reused when present",
    )
    parser.add_argument("--root", help="raw dataset root for --dataset")
    parser.add_argument("--cache", help="cache directory for --dataset (default: the preprocessor's)")
    parser.add_argument("--out", required=True, help="output directory (config.json, log.jsonl, last.pt, best.pt)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt (same data and config)")
    parser.add_argument("--overwrite", action="store_true", help="replace a run already in OUT")
    parser.add_argument("--keep-last", type=int, default=0, metavar="K",
                        help="also keep epoch-NNNN.pt (resumable) of the latest K epochs (default 0: last.pt only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """``hypliloc train``: the cache is ``--data`` or made from ``--dataset`` / ``--root`` (``--cache``); the flags
    that would not apply (``--data`` with ``--dataset``, ``--root`` or ``--cache`` without it, ``--preprocess``
    settings that differ from those of the ``--data`` cache: :func:`hypliloc.prepare.check_preprocess_given`) are
    refused; ``--dataset`` makes the cache with :func:`hypliloc.prepare.prepare_data_once`."""
    config = config_from_args(args)
    data = args.data
    if args.dataset:
        if not args.root:
            raise ValueError("--dataset needs --root")
        if data is not None:
            raise ValueError(f"--data {data} and --dataset {args.dataset}: give one (--data trains on that cache, "
                             "--dataset makes one)")
        data = prepare_data_once(args.dataset, args.root, config, args.cache, progress=not args.no_progress)
    else:
        unused = [flag for flag, value in (("--root", args.root), ("--cache", args.cache)) if value]
        if unused:
            raise ValueError(f"{' and '.join(unused)}: used only with --dataset (to make a cache); with --data the "
                             "cache is given")
        if data is not None:
            check_preprocess_given(parse_key_values(args.preprocess, "--preprocess"), data)
    if data is None:
        raise ValueError("give --data CACHE_DIR or --dataset NAME --root DIR")
    result = train(config, data, args.out, resume=args.resume, progress=not args.no_progress, overwrite=args.overwrite,
                   keep_last=args.keep_last, command=getattr(args, "argv", None))
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 130 if result["interrupted"] else 0  # 128 + SIGINT, as a shell reports a Ctrl-C


if __name__ == "__main__":  # python -m hypliloc.train (torchrun's entry point) is the hypliloc train command
    from hypliloc.cli import main

    sys.exit(main(["train", *sys.argv[1:]], command_line=["python", "-m", "hypliloc.train", *sys.argv[1:]]))
