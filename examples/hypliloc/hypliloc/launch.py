"""Local data-parallel training: ``TrainConfig.processes = N`` runs :func:`hypliloc.train.train` in N processes here
(``train`` hands itself to :func:`launch_local`, so this module imports nothing of the training code).

What ``torchrun --standalone --nproc_per_node=N -m hypliloc.train ...`` does, from inside one call: N processes are
spawned, each told its rank through the variables torchrun sets (``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``,
``MASTER_ADDR``, ``MASTER_PORT``: a free port on 127.0.0.1), and each runs the same ``train(...)``, which then joins
the gloo process group and trains its share of every global batch (``batch_size / N`` samples). Rank 0 writes every
file; its return value is returned here.

Why: on a small CPU machine N processes of one intra-op thread each keep the cores busier than one process with N
threads, and they synchronise once per step (the gradient all-reduce) instead of at every operator. Measured on the
2-core machine, tiny preset, the training loop's steps.csv: 1 process with 1 thread and batch 16, 78 samples/s;
1 process, 2 threads, batch 16, 107; 2 processes of 1 thread, global batch 32, 135 (docs/hypliloc.md, "The demo").

Ctrl-C reaches every process of the terminal's process group: each finishes its step, they agree to stop at the
same step (the loop all-reduces the stop flag), rank 0 alone says so and writes a resumable ``last.pt``; this process
ignores the first SIGINT meanwhile and returns rank 0's result (``"interrupted": True``). The cache is checked to fit
the model before the processes start (:func:`hypliloc.prepare.fit_to_cache`). When a process fails, the others are
stopped and its error is raised here with its type when that is a built-in ``ValueError`` or ``OSError`` kind (the
user errors the command line prints as one ``error:`` line; a subclass of them as its nearest built-in class,
with its message), else as a ``RuntimeError`` naming the rank and type.
"""

from __future__ import annotations

import builtins
import os
import signal
import socket
from multiprocessing.connection import wait
from collections.abc import Callable
from typing import Any

import torch.multiprocessing as mp

__all__ = ["launch_local", "free_port"]

def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, train: Callable[..., dict], kwargs: dict, results) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), LOCAL_WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    try:
        result = train(**kwargs)
    except BaseException as err:  # reported to the parent, which raises it there
        # the nearest built-in class (hypliloc's WriteError / RunDirLocked are OSErrors), with the message as is
        kind = next(c.__name__ for c in type(err).__mro__ if getattr(builtins, c.__name__, None) is c)
        results.put(("error", rank, kind, str(err)))
        raise SystemExit(1) from None
    if rank == 0:
        results.put(("result", 0, result))


def launch_local(processes: int, train: Callable[..., dict], kwargs: dict[str, Any]) -> dict:
    """``train(**kwargs)`` (:func:`hypliloc.train.train`; a module-level function, which spawned processes import
    by name) in ``processes`` spawned processes; returns rank 0's result dict."""
    if processes < 2:
        raise ValueError(f"launch_local needs at least 2 processes, got {processes}")
    ctx = mp.get_context("spawn")
    results = ctx.SimpleQueue()
    port = free_port()
    procs = [ctx.Process(target=_worker, args=(rank, processes, port, train, kwargs, results), daemon=False)
             for rank in range(processes)]
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # the children handle Ctrl-C; this one waits for them
    try:
        for p in procs:
            p.start()
        running = {p.sentinel: p for p in procs}
        failed = False
        while running:
            for sentinel in wait(list(running)):
                p = running.pop(sentinel)
                p.join()
                if p.exitcode != 0 and not failed:
                    failed = True
                    for other in running.values():  # a peer left: the rest would wait for it forever
                        other.terminate()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join()
        signal.signal(signal.SIGINT, previous)
    messages = []
    while not results.empty():
        messages.append(results.get())
    errors = [m for m in messages if m[0] == "error"]
    if errors:
        _, rank, kind, text = min(errors, key=lambda m: m[1])
        cls = getattr(builtins, kind, None)
        if isinstance(cls, type) and issubclass(cls, (ValueError, OSError)):
            raise cls(text)
        raise RuntimeError(f"training process {rank} of {processes} failed: {kind}: {text}")
    done = [m for m in messages if m[0] == "result"]
    if not done:
        codes = {i: p.exitcode for i, p in enumerate(procs)}
        raise RuntimeError(f"the training processes ended without a result (exit codes {codes})")
    return done[0][2]
