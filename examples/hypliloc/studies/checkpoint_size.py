"""Size on disk of best.pt (weights and configs) against last.pt (plus Adam's state), per training preset.

Builds each preset's network and loss, takes one Adam step (so both moment buffers exist, as after any real
step) and writes the two layouts ``hypliloc train`` writes (``best.pt`` without optimizer, scheduler and RNG state;
``last.pt`` with them) to a temporary directory.

``python -m examples.hypliloc.studies.checkpoint_size``
"""

from __future__ import annotations

import os
import tempfile

import torch

from hypliloc import checkpoint as ckpt_io
from hypliloc.config import PRESETS
from hypliloc.train import TrainStep, build_loss_from_config, build_model_from_config, make_optimizer, make_scheduler


def main() -> None:
    print("| preset | parameters (M) | best.pt (MB) | last.pt (MB) |")
    print("|---|---:|---:|---:|")
    for name, config in PRESETS.items():
        step = TrainStep(build_model_from_config(config), build_loss_from_config(config))
        optimizer = make_optimizer(step.parameters(), config)
        scheduler = make_scheduler(optimizer, config)
        for p in step.parameters():
            p.grad = torch.zeros_like(p)
        optimizer.step()
        weights = {"format": ckpt_io.FORMAT, "config": config.to_dict(), "model": step.model.state_dict(),
                   "loss": step.loss_fn.state_dict()}
        full = {**weights, "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                "rng": ckpt_io.rng_state()}
        with tempfile.TemporaryDirectory() as d:
            sizes = [os.path.getsize(ckpt_io.atomic_save(s, os.path.join(d, f))) / 1e6
                     for s, f in ((weights, "best.pt"), (full, "last.pt"))]
        params = sum(p.numel() for p in step.parameters()) / 1e6
        print(f"| {name} | {params:.2f} | {sizes[0]:.1f} | {sizes[1]:.1f} |")


if __name__ == "__main__":
    main()
