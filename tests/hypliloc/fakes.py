"""Fakes that follow the model / data contracts of the training loop, shared by the training, evaluation and DDP
tests (a helper module, not a test module).

``FakeModel``: ``model(points, image, bev=None) -> {"t", "q", "heads"}``; ``FakeScans``: dataset items
``{"points", "image", "t", "q", "timestamp", "run"}`` with ``.stats``; ``run_fake`` trains them.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from hypliloc.config import PRESETS
from hypliloc.train import train

N_POINTS, IMAGE_SHAPE = 24, (1, 4, 6)


class FakeModel(nn.Module):
    """A few-hundred-parameter stand-in with the real model's call signature (and a dropout, to use the RNG)."""

    def __init__(self, dropout=0.2):
        super().__init__()
        self.config = SimpleNamespace(num_points=N_POINTS, image_shape=IMAGE_SHAPE, use_sph=True)
        self.point_mlp = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 16))
        self.image_fc = nn.Linear(int(np.prod(IMAGE_SHAPE)), 8)
        self.drop = nn.Dropout(dropout)
        self.t_head = nn.Linear(24, 3)
        self.q_head = nn.Linear(24, 3)

    def forward(self, points, image, bev=None):
        f = torch.cat([self.point_mlp(points).amax(dim=1), self.image_fc(image.flatten(1))], dim=1)
        f = self.drop(f)
        t, q = self.t_head(f), 0.1 * self.q_head(f)
        return {"t": t, "q": q, "heads": {"fused": {"t": t, "q": q}}}


class FakeLoss(nn.Module):
    """The PoseLoss form ``exp(-sx) L1(t) + sx + exp(-sq) L1(q) + sq`` with learnable ``sx, sq``."""

    def __init__(self, sx_init=0.0, sq_init=-3.0):
        super().__init__()
        self.sx = nn.Parameter(torch.tensor(sx_init))
        self.sq = nn.Parameter(torch.tensor(sq_init))

    def forward(self, out, t, q):
        lt = (out["t"] - t).abs().mean()
        lq = (out["q"] - q).abs().mean()
        loss = torch.exp(-self.sx) * lt + self.sx + torch.exp(-self.sq) * lq + self.sq
        return loss, {"l_t": float(lt.detach()), "l_q": float(lq.detach())}


class FakeScans(Dataset):
    """Random scans whose pose is a function of the points (so it can be learned); runs "a" and "b".

    Targets are normalised translations and log-quaternions; ``augment`` permutes point order with torch's RNG
    (in the loading process), as the real dataset's augmentation does.
    """

    def __init__(self, n=32, seed=0, augment=False, nan_at=None):
        g = np.random.default_rng(seed)
        self.points = g.normal(size=(n, N_POINTS, 3)).astype(np.float32)
        self.images = g.normal(size=(n, *IMAGE_SHAPE)).astype(np.float32)
        self.t = self.points.mean(axis=1) * 3.0
        self.q = 0.05 * self.points[:, 0, :]
        if nan_at is not None:
            self.t[nan_at] = np.nan
        self.runs = ["a" if i < n // 2 else "b" for i in range(n)]
        self.augment = augment
        self.stats = {"t_mean": [100.0, -50.0, 2.0], "t_std": [20.0, 10.0, 1.0]}

    def __len__(self):
        return len(self.t)

    def __getitem__(self, i):
        pts = torch.from_numpy(self.points[i])
        if self.augment:
            pts = pts[torch.randperm(pts.shape[0])]
        return {
            "points": pts,
            "image": torch.from_numpy(self.images[i]),
            "t": torch.from_numpy(self.t[i]),
            "q": torch.from_numpy(self.q[i]),
            "timestamp": i,
            "run": self.runs[i],
        }


def fake_datasets(n_train=32, n_val=8, nan_at=None):
    return {"train": FakeScans(n_train, 0, augment=True, nan_at=nan_at), "val": FakeScans(n_val, 1)}


def fake_config(**kw):
    """The ``paper`` preset's loop settings (one process, torch's threads, the step schedule) sized for the fakes,
    in float32 (``amp="none"``: the preset's ``"auto"`` would train bfloat16 on a CPU that has it natively, and the
    loop's tests compare runs to float32 rounding); ``kw`` replaces fields."""
    base = dict(model="fake", epochs=2, batch_size=8, lr=1e-2, num_workers=0, seed=3, eval_every=1, eval_batch_size=8,
                amp="none")
    base.update(kw)
    return dataclasses.replace(PRESETS["paper"], **base)


def run_fake(config, out, dropout=0.2, **kw):
    torch.manual_seed(config.seed)  # as train() seeds before it builds the real model
    model, loss = FakeModel(dropout), FakeLoss(config.sx_init, config.sq_init)
    datasets = kw.pop("datasets", None) or fake_datasets()
    result = train(config, None, out, model=model, loss_fn=loss, datasets=datasets, progress=False, **kw)
    return result, model, loss


def assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
