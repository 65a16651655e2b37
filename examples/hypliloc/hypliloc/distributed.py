"""Where a process runs: its torch device and its place in a torchrun / DDP process group.

``resolve_device`` turns a configured name (``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:K"``) into a
``torch.device``; ``setup_distributed`` joins the process group that torchrun (or :mod:`hypliloc.launch`)
describes with the environment variables ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``: backend gloo on CPU,
nccl on CUDA. With ``WORLD_SIZE`` unset or 1 the process is alone (rank 0 of 1) and nothing is joined.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "setup_distributed", "resolve_device", "env_world_size", "env_local_rank"]


@dataclass(frozen=True)
class DistInfo:
    """This process's ``rank`` among ``world_size`` processes, and its ``local_rank`` on its machine."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes files and validates."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """Whether there are other processes to synchronise with."""
        return self.world_size > 1


def env_world_size() -> int:
    """``WORLD_SIZE`` of the environment (1 when unset): the processes torchrun started."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def env_local_rank() -> int:
    """``LOCAL_RANK`` of the environment (0 when unset): this process's index on its machine."""
    return int(os.environ.get("LOCAL_RANK", "0"))


def setup_distributed(device: torch.device) -> DistInfo:
    """Join the torchrun process group when ``WORLD_SIZE > 1`` (gloo on CPU, nccl on CUDA)."""
    world = env_world_size()
    if world <= 1:
        return DistInfo()
    info = DistInfo(int(os.environ["RANK"]), world, env_local_rank())
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return info


def resolve_device(name, local_rank: int = 0) -> torch.device:
    """``"auto"`` (cuda when available), ``"cpu"``, ``"cuda"`` (this process's ``local_rank``), ``"cuda:K"`` or a
    ``torch.device``.

    Every command that takes ``--device`` resolves it here before its work starts, so a wrong one is the same one
    line everywhere (:func:`hypliloc.cli.guarded`).

    Raises:
        ValueError: a name that is none of these (``gpu``, ``cuda:x``), a CUDA device without CUDA, or a CUDA
            index this machine does not have (each named).
    """
    name = str(name)
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    match = re.fullmatch(r"cuda(?::(\d+))?", name)
    if match is None and name != "cpu":
        raise ValueError(f"unknown device {name!r}; use auto, cpu, cuda or cuda:K")
    if match is not None:
        if not torch.cuda.is_available():
            raise ValueError(f"device={name!r} but torch.cuda.is_available() is False")
        index = int(match.group(1)) if match.group(1) is not None else local_rank
        count = torch.cuda.device_count()
        if index >= count:
            raise ValueError(f"device={name!r} (index {index}) but this machine has {count} CUDA device(s)")
        torch.cuda.set_device(index)
        return torch.device("cuda", index)
    return torch.device("cpu")
