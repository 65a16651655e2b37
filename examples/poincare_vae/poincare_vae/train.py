"""Fit one VAE (one latent, one seed) and score it on the held-out observations."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import geoopt
import torch

from poincare_vae.data import Hierarchy
from poincare_vae.model import VAE

__all__ = ["TrainConfig", "RunResult", "train_vae"]


@dataclass(frozen=True)
class TrainConfig:
    """Knobs of one run: model size, ``steps`` of Riemannian Adam (``lr``, minibatches of ``batch``, one posterior
    draw per datum), and the ``eval_k`` posterior draws per test datum behind the reported scores (evaluated in
    chunks of ``eval_batch`` data)."""

    latent_dim: int = 2
    hidden: int = 200
    c: float = 1.0
    steps: int = 4000
    batch: int = 128
    lr: float = 3e-3
    eval_k: int = 500
    eval_batch: int = 64

    def __post_init__(self) -> None:
        for name in ("latent_dim", "hidden", "steps", "batch", "eval_k", "eval_batch"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name in ("c", "lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class RunResult:
    """Scores of one run in nats per test datum (``elbo``, ``log_likelihood``: the ``eval_k``-draw importance
    estimate), the posterior means of the test data ``test_means: (M, D)`` (points of the ball for the Poincare
    latent), wall ``seconds`` of training and evaluation, and the training loss (negative one-draw ELBO) per
    step, and the trained ``model``."""

    latent: str
    seed: int
    elbo: float
    log_likelihood: float
    test_means: torch.Tensor
    seconds: float
    losses: list[float] = field(repr=False)
    model: VAE = field(repr=False)


@torch.no_grad()
def evaluate(model: VAE, x: torch.Tensor, k: int, chunk: int) -> tuple[float, float, torch.Tensor]:
    """Mean ELBO and importance-sampled log-likelihood over ``x`` with ``k`` draws per datum, and the posterior
    means ``(M, D)``."""
    elbos, lls, means = [], [], []
    for xb in x.split(chunk):
        elbo, ll = model.scores(xb, k)
        elbos.append(elbo)
        lls.append(ll)
        means.append(model.posterior(xb).mean if model.latent == "euclidean" else model.posterior(xb).loc)
    return float(torch.cat(elbos).mean()), float(torch.cat(lls).mean()), torch.cat(means)


def train_vae(data: Hierarchy, latent: str, seed: int, config: TrainConfig = TrainConfig(),
              progress: bool = False) -> RunResult:
    """Train ``VAE(latent=latent)`` on ``data.x_train`` from ``seed`` (initialisation, minibatches, posterior
    draws: ``torch.manual_seed(seed)``) and score it on ``data.x_test``. With ``progress``, a line goes to stderr
    every 500 steps (mean training loss of those steps, elapsed seconds)."""
    torch.manual_seed(seed)
    model = VAE(data.x_train.shape[1], config.latent_dim, config.hidden, latent, config.c)
    opt = geoopt.optim.RiemannianAdam(model.parameters(), lr=config.lr)
    n = data.x_train.shape[0]
    losses = []
    start = time.perf_counter()
    for _ in range(config.steps):
        xb = data.x_train[torch.randint(n, (min(config.batch, n),))]
        loss = -model.elbo(xb).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if progress and len(losses) % 500 == 0:
            print(f"{latent} seed {seed}: step {len(losses)}/{config.steps}, loss {sum(losses[-500:]) / 500:.3f}, "
                  f"{time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    elbo, ll, means = evaluate(model, data.x_test, config.eval_k, config.eval_batch)
    return RunResult(latent, seed, elbo, ll, means, time.perf_counter() - start, losses, model)
