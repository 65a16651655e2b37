"""Training configuration: one frozen dataclass, named presets, and the CLI flags generated from its fields.

The training run's knobs live here; the network's are :mod:`hypliloc.model.config` (``ModelConfig``), and
:mod:`hypliloc.configfile` reads ``--config`` files into either.

``TrainConfig`` holds every training knob (optimisation, schedule, data loading, mixed precision, validation
cadence) plus the model preset / overrides and the preprocessing overrides, so a run is fully described by its
``config.json``. ``--preset NAME`` picks a preset; every field is also a flag (``--batch-size 8``) that overrides it.

One default everywhere: ``DEFAULT_PRESET`` (``tiny``, the recipe that trains on a 2-core CPU) is what
``hypliloc train`` uses without ``--preset``, and so do ``hypliloc preprocess`` (its ``tiny`` settings are the
``tiny`` model's input, so the two commands without a preset fit together), ``hypliloc bench`` (the ``tiny`` model)
and the demo. ``TrainConfig()`` is that preset: its field defaults are the ``tiny`` recipe, and ``PRESETS["paper"]``
writes the paper's out field by field. The model is another matter: ``hypliloc.model.ModelConfig()`` is the paper's
network as printed, the reference its field comments and the ablation rows are stated against;
``MODEL_PRESETS["paper"]`` is that network in the published code's fusion layout (the printed layout's fused head
did not learn, docs/hypliloc.md), and ``TrainConfig().model`` names the ``tiny`` one.

Presets:

* ``paper``: the paper's Sec. 4.1 settings: Adam, weight decay 5e-4, batch 32, 150 epochs; the step schedule of the
  published code (StepLR, step 20, gamma 0.5), model preset ``paper``; torch's default threads, one process, two
  loader workers, validated every epoch. Two values are not the paper's: lr 1e-4 (the published code's; the paper
  prints 1e-3) and ``sq_init = 2`` (the published code starts at -3). As published, the fused head's translation
  stayed at the constant pose's in 5 epochs on the simulated city (99 % of its error) and lr 1e-4 alone left it at
  87 % after 3; with both changes it ended 2 epochs at 34 % (records in docs/runs/paper-recipe*, docs/results.md,
  "The paper preset with its own training recipe").
* ``tiny`` (``TrainConfig()``): the ``tiny`` model on the simulated city, for ``make demo``: 10 epochs (validated
  every 2), global batch 32 over two local processes of one intra-op thread each (``processes=2``,
  :mod:`hypliloc.launch`; data loaded in the training processes), Adam lr 1e-3 without weight decay, cosine
  schedule, bfloat16 autocast where the machine computes it natively and float32 elsewhere (``amp="auto"``,
  :mod:`hypliloc.precision`), the loss's initial weights ``sx_init = 0`` and ``sq_init = 2`` (rotation weight e^-2
  at the start); the cache's 1024 points sampled uniformly at random, the model's centroids chosen by farthest
  point sampling (the ``tiny`` model). Ten epochs are the fewest that met the demo's targets (test median <= 10 m,
  mean <= 20 m, rotation median <= 4 deg) in the probes of docs/runs/demo-probes (``fps-e10`` against 8-epoch
  probes); the demo records in docs/runs/demo/ give the time they take. How the recipe was chosen (runs on the default city, 16 training
  runs at 0.5 s, 7569 scans: two processes against one, batch 32 against 16, ``sq_init`` 2 against 0 and 1, the
  probes that did not help) is in docs/changelog.md (2026-12-15); the probes of the current recipe are in
  docs/runs/demo-probes/ and docs/hypliloc.md ("The demo").
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

from hypliloc.fieldcheck import check_fields

SCHEDULES = ("step", "cosine", "constant")
AMP_MODES = ("auto", "none", "bf16")
NONFINITE_POLICIES = ("raise", "skip")
DEVICES = ("auto", "cpu", "cuda")


def _tiny_preprocess() -> dict:
    return {"sampling": "random"}


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of one training run; the field defaults are the ``tiny`` preset (``TrainConfig() ==
    PRESETS["tiny"]``), ``PRESETS["paper"]`` the paper's recipe (see the module docstring for both)."""

    #: model preset for ``hypliloc.model.build_model`` and keyword overrides of its fields
    model: str = "tiny"
    model_overrides: dict = field(default_factory=dict)
    #: overrides of the data team's ``PreprocessConfig`` fields (point count / image size come from the model)
    preprocess: dict = field(default_factory=_tiny_preprocess)
    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    #: "step" (StepLR(step_size, gamma), per epoch), "cosine" (to 0 over ``epochs``) or "constant"
    schedule: str = "cosine"
    step_size: int = 20
    gamma: float = 0.5
    #: initial values of the loss's learnable weights s_x, s_q (the PoseLoss of the paper's Eq. for L)
    sx_init: float = 0.0
    sq_init: float = 2.0
    #: score each predicted log-quaternion against the nearer of log q* and log(-q*) (``PoseLoss(antipodal=True)``,
    #: no cut at a half turn); False is the paper's loss
    antipodal_rotation: bool = False
    seed: int = 0
    #: torch intra-op threads per process; 0 keeps torch's default (one per core). On a machine shared with other
    #: jobs, 1 avoids threads waiting on each other (measured: 8x faster training on a loaded 2-core machine)
    threads: int = 1
    #: training processes on this machine (``hypliloc.launch``: what torchrun --standalone --nproc_per_node would
    #: start); ``batch_size`` is the global batch, split between them. Not used under torchrun, which sets the count
    processes: int = 2
    num_workers: int = 0
    #: "auto": "bf16" where the device computes bfloat16 natively, else "none" (hypliloc.precision, decided when a
    #: run starts or resumes); "bf16": torch.autocast bfloat16 in forward (slow where emulated); "none": float32
    amp: str = "auto"
    #: max global gradient norm; 0 disables clipping
    grad_clip: float = 0.0
    #: validate (and maybe write best.pt) every this many epochs, and after the last epoch
    eval_every: int = 2
    eval_batch_size: int = 32
    #: what a NaN/Inf loss does: "raise" stops the run naming epoch/step; "skip" drops the batch, counted and logged
    nonfinite: str = "raise"
    #: the data team's training augmentation (random point permutation etc.)
    augment: bool = True
    #: with ``augment``: turn each training scan about the sensor's vertical axis by up to this many degrees, with
    #: the pose updated to match (``LidarPoseDataset(yaw_jitter_deg=...)``); 0 turns nothing
    yaw_jitter_deg: float = 0.0
    #: with ``augment``: move each training scan's sensor by up to this many metres along each horizontal axis of its
    #: frame, inputs re-rendered from there and the target moved to match (``LidarPoseDataset(view_shift_m=...)``)
    view_shift_m: float = 0.0
    #: sampling weight of the training scans taken in a turn (heading changing by more than 5 deg a scan,
    #: ``hypliloc.data.dataset.TURN_DEG_PER_SCAN``) against 1 for the rest: 1 visits every scan once an epoch (``DistributedSampler``); above 1 an epoch
    #: is as many draws with replacement, turning scans ``turn_weight`` times as likely (``hypliloc.train``)
    turn_weight: float = 1.0
    device: str = "auto"

    def __post_init__(self) -> None:
        checks = {
            "schedule": (self.schedule, SCHEDULES),
            "amp": (self.amp, AMP_MODES),
            "nonfinite": (self.nonfinite, NONFINITE_POLICIES),
            "device": (self.device, DEVICES),
        }
        for name, (value, allowed) in checks.items():
            if value not in allowed:
                raise ValueError(f"{name}={value!r} is not one of {allowed}")
        for name in ("epochs", "batch_size", "eval_every", "eval_batch_size", "step_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_workers < 0 or self.threads < 0:
            raise ValueError(f"num_workers and threads must be >= 0, got {self.num_workers}, {self.threads}")
        if not isinstance(self.processes, int) or self.processes < 1:
            raise ValueError(f"processes must be an int >= 1, got {self.processes!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.weight_decay < 0 or self.grad_clip < 0:
            raise ValueError(f"weight_decay and grad_clip must be >= 0, got {self.weight_decay}, {self.grad_clip}")
        if not (isinstance(self.turn_weight, (int, float)) and math.isfinite(self.turn_weight)
                and self.turn_weight >= 1):
            raise ValueError(f"turn_weight must be a number >= 1, got {self.turn_weight!r}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("model_overrides", "preprocess"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be a dict, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig fields: {sorted(unknown)}")
        return cls(**d)


#: the preset every command uses when none is given (``hypliloc train``, ``hypliloc preprocess``, ``hypliloc bench``,
#: the demo); ``TrainConfig()`` is this preset
DEFAULT_PRESET = "tiny"

PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(
        model="paper",  # the paper's network, published fusion layout (hypliloc.model.MODEL_PRESETS["paper"])
        preprocess={},  # the model's point count and image size, FPS as the published code (prepare_data)
        epochs=150,  # Sec. 4.1: 150 epochs
        batch_size=32,  # Sec. 4.1: batch 32
        lr=1e-4,  # the published code's; Sec. 4.1 prints 1e-3, whose translation did not learn (module docstring)
        weight_decay=5e-4,  # Sec. 4.1 and the published code: weight decay 5e-4
        schedule="step",  # the published code's schedule: StepLR(step_size=20, gamma=0.5) per epoch
        step_size=20,
        gamma=0.5,
        sx_init=0.0,  # the published code's initial translation weight (hypliloc.loss.PoseLoss)
        sq_init=2.0,  # not the published -3 (rotation weighed e^3 times translation at the start): the tiny recipe's
        threads=0,  # not the paper's: torch's default threads, one process, two loader workers
        processes=1,
        num_workers=2,
        eval_every=1,  # validated after every epoch
    ),
    "tiny": TrainConfig(),
}


def get_preset(name: str, **overrides: Any) -> TrainConfig:
    """The preset ``name`` with ``overrides`` (field=value) replaced."""
    if name not in PRESETS:
        raise ValueError(f"unknown training preset {name!r}; choose from {sorted(PRESETS)}")
    try:
        return dataclasses.replace(PRESETS[name], **overrides)
    except TypeError as e:
        raise ValueError(f"bad override for preset {name!r}: {e}") from e


# ---------------------------------------------------------------------------------------------------------------
# CLI: one flag per field


def parse_key_values(items: list[str] | None, flag: str) -> dict:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}``; values read as Python literals when they parse as one.

    The keys and the values' types are checked where the dict is applied (:func:`hypliloc.fieldcheck.check_fields`,
    called by :func:`config_from_args` for ``--model-overrides`` / ``--preprocess`` and by
    ``hypliloc.model.get_config`` for ``hypliloc bench --override``), against the fields they set."""
    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} expects KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def _bool(s: str) -> bool:
    v = s.lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean, got {s!r}")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--preset`` and one ``--field-name`` flag per TrainConfig field (default: the preset's value)."""
    g = parser.add_argument_group("training configuration (--preset, then per-field overrides)")
    g.add_argument("--preset", default=DEFAULT_PRESET, choices=sorted(PRESETS),
                   help=f"training preset (default: {DEFAULT_PRESET}: the tiny model, {PRESETS[DEFAULT_PRESET].epochs} "
                        f"epochs, sized for a CPU; paper: the paper's recipe, {PRESETS['paper'].epochs} epochs of "
                        "the paper model)")
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        shown = {n: getattr(p, f.name) for n, p in PRESETS.items()}
        help_text = f"preset values: {shown}"
        if f.name in ("model_overrides", "preprocess"):
            g.add_argument(flag, action="append", metavar="KEY=VALUE", help=f"repeatable; {help_text}")
        elif f.name in ("schedule", "amp", "nonfinite", "device"):
            choices = {"schedule": SCHEDULES, "amp": AMP_MODES, "nonfinite": NONFINITE_POLICIES, "device": DEVICES}
            g.add_argument(flag, choices=choices[f.name], help=help_text)
        elif f.type in (bool, "bool"):
            g.add_argument(flag, type=_bool, metavar="BOOL", help=help_text)
        else:
            kind = {"int": int, "float": float, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
            g.add_argument(flag, type=kind, help=help_text)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The preset named by ``args.preset`` with every flag that was given applied on top."""
    overrides: dict = {}
    for f in fields(TrainConfig):
        value = getattr(args, f.name, None)
        if value is None:
            continue
        if f.name in ("model_overrides", "preprocess"):
            flag = "--" + f.name.replace("_", "-")
            given = parse_key_values(value, flag)
            check_fields(_override_class(f.name), given, f"{flag} (or [train.{f.name}])")
            base = dict(getattr(PRESETS[args.preset], f.name))
            base.update(given)
            value = base
        overrides[f.name] = value
    return get_preset(args.preset, **overrides)


def _override_class(name: str) -> type:
    """The dataclass whose fields the ``KEY=VALUE`` flag ``name`` sets."""
    if name == "model_overrides":
        from hypliloc.model.config import ModelConfig

        return ModelConfig
    from hypliloc.data.preprocess import PreprocessConfig

    return PreprocessConfig
