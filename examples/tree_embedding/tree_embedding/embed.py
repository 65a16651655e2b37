r"""Train one embedding of a tree: points in the Poincare ball (hypgeo or geoopt) or in Euclidean space.

Three objectives (``EmbedConfig.loss``), the first two Nickel and Kiela's softmax ranking (NeurIPS 2017, eq. 6),
:math:`-\log\big(e^{-d(u,v)} / (e^{-d(u,v)} + \sum_w e^{-d(u,w)})\big)` over sampled positive pairs ``(u, v)``
and ``negatives`` sampled nodes ``w``:

- ``"hypernym"`` (default; the paper's reconstruction setting): ``v`` an ancestor of ``u``, ``w`` any node that is
  not an ancestor of ``u`` (descendants included).
- ``"ranking"``: ``(u, v)`` a closure pair in either direction, ``w`` unrelated to ``u`` (neither ancestor nor
  descendant). It asks a node to be near both its ancestors and its descendants, which no embedding can give a
  node high in a deep tree (its sibling is nearer than its grandchildren), and it was the default until the
  scrutiny described in the README.
- ``"stress"`` (in the spirit of Sala et al., ICML 2018): over the tree edges and random pairs,
  :math:`\operatorname{mean}\,(d(x_u, x_v) / (\tau\, d_T(u, v)) - 1)^2` with a learned scale
  :math:`\tau = \exp(\log\tau)`.

Burn-in (Nickel and Kiela, section 3): the first ``burnin`` steps run at ``lr * burnin_lr_factor`` and draw the
ranking losses' negatives in proportion to ``(1 + number of descendants)^0.75``, so the top of the tree is pushed
apart before the leaves spread; then the learning rate decays from ``lr`` to 0 on a cosine.

Every geometry uses the same ``geoopt.optim.RiemannianAdam`` (on a plain parameter it is Adam), the same
initialisation and the same sampled pairs (one seeded generator), in float32.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import geoopt
import numpy as np
import torch

from hypgeo import poincare
from hypgeo.manifold import PoincareBall
from tree_embedding.trees import Tree

__all__ = ["GEOMETRIES", "PRESETS", "EmbedConfig", "Embedding", "embed_tree", "embedded_distances"]

GEOMETRIES = ("hypgeo", "geoopt", "euclidean")
UNIGRAM_POWER = 0.75


@dataclass(frozen=True)
class EmbedConfig:
    """Knobs of one training run (float32 throughout)."""

    dim: int = 2
    loss: str = "hypernym"
    steps: int = 3000
    lr: float = 0.1
    random_pairs: int = 4096
    edge_batch: int = 512
    negatives: int = 50
    init_norm: float = 1e-3
    burnin: int = 600
    burnin_lr_factor: float = 0.1
    seed: int = 0


PRESETS = {
    "full": EmbedConfig(),
    "tiny": EmbedConfig(steps=80, random_pairs=256, negatives=10, burnin=10),
}


@dataclass(frozen=True)
class Embedding:
    """A trained embedding: ``points: (n, dim)`` float32, the learned scale ``tau``, the loss history."""

    geometry: str
    points: torch.Tensor
    tau: float
    seconds: float
    losses: list[float] = field(repr=False)


def _distance_fn(geometry: str):
    if geometry == "hypgeo":
        ball = PoincareBall(1.0)
        return ball, ball.dist
    if geometry == "geoopt":
        ball = geoopt.PoincareBall(c=1.0)
        return ball, ball.dist
    return None, lambda x, y: torch.linalg.vector_norm(x - y, dim=-1)


@dataclass(frozen=True)
class _Targets:
    """What the losses read: path lengths ``(n, n)``, tree edges ``(n-1, 2)``, closure pairs ``(P, 2)`` as
    ``(ancestor, descendant)``, the closure and the strict-ancestor relation as bools ``(n, n)``."""

    tree_dist: torch.Tensor
    edges: torch.Tensor
    pairs: torch.Tensor
    related: torch.Tensor
    hypernyms: torch.Tensor
    unigram: torch.Tensor

    @classmethod
    def of(cls, tree: Tree, tree_dist: np.ndarray) -> "_Targets":
        related = tree.closure()
        pairs = np.argwhere(np.triu(related))  # row < column; ancestors have the smaller index (parent[i] < i)
        return cls(
            torch.as_tensor(tree_dist, dtype=torch.float32),
            torch.as_tensor(tree.edges),
            torch.as_tensor(pairs),
            torch.as_tensor(related),
            torch.as_tensor(tree.hypernyms()),
            torch.as_tensor((1.0 + tree.hypernyms().sum(0)) ** UNIGRAM_POWER),
        )


def _negatives(targets: _Targets, gen, config, burnin: bool) -> torch.Tensor:
    """``(edge_batch, negatives)`` node ids: uniform, or during burn-in in proportion to
    ``(1 + number of descendants)^0.75`` (Nickel and Kiela's burn-in; the released code's unigram table)."""
    shape = (config.edge_batch, config.negatives)
    if burnin:
        return torch.multinomial(targets.unigram, shape[0] * shape[1], replacement=True, generator=gen).view(shape)
    return torch.randint(targets.tree_dist.shape[0], shape, generator=gen)


def _stress_loss(dist, points, log_tau, targets: _Targets, gen, config, burnin: bool) -> torch.Tensor:
    """Relative stress over all tree edges and ``config.random_pairs`` random pairs ``u != v``."""
    n = targets.tree_dist.shape[0]
    u = torch.randint(n, (config.random_pairs,), generator=gen)
    v = (u + torch.randint(1, n, (config.random_pairs,), generator=gen)) % n  # never u itself
    u = torch.cat([targets.edges[:, 0], u])
    v = torch.cat([targets.edges[:, 1], v])
    ratio = dist(points[u], points[v]) / (torch.exp(log_tau) * targets.tree_dist[u, v])
    return (ratio - 1.0).square().mean()


def _softmax_loss(dist, points, u, v, w, excluded: torch.Tensor) -> torch.Tensor:
    r"""Eq. 6 of Nickel and Kiela for nodes ``u: (E,)``, positives ``v: (E,)`` and drawn nodes ``w: (E, K)``, mean
    over the batch: :math:`-\log\big(e^{-d(u,v)} / (e^{-d(u,v)} + \sum_w e^{-d(u,w)})\big)`, where a draw with
    ``w == u`` or ``excluded[u, w]`` (``(n, n)`` bool) drops out of the sum."""
    candidates = torch.cat([v[:, None], w], dim=1)  # (E, 1 + K)
    d = dist(points[u][:, None, :].expand(-1, candidates.shape[1], -1), points[candidates])
    negative_ok = ~excluded[u[:, None], w] & (w != u[:, None])
    logits = torch.cat([-d[:, :1], (-d[:, 1:]).masked_fill(~negative_ok, float("-inf"))], dim=1)
    return (torch.logsumexp(logits, dim=1) + d[:, 0]).mean()


def _ranking_loss(dist, points, log_tau, targets: _Targets, gen, config, burnin: bool) -> torch.Tensor:
    r"""Nickel-Kiela softmax ranking on the transitive closure: for sampled related pairs ``(u, v)`` (either
    direction) and ``config.negatives`` random nodes ``w`` unrelated to ``u``,
    :math:`-\log\big(e^{-d(u,v)} / (e^{-d(u,v)} + \sum_w e^{-d(u,w)})\big)`."""
    pick = torch.randint(targets.pairs.shape[0], (config.edge_batch,), generator=gen)
    flip = torch.rand(config.edge_batch, generator=gen) < 0.5
    u = torch.where(flip, targets.pairs[pick, 1], targets.pairs[pick, 0])
    v = torch.where(flip, targets.pairs[pick, 0], targets.pairs[pick, 1])
    return _softmax_loss(dist, points, u, v, _negatives(targets, gen, config, burnin), targets.related)


def _hypernym_loss(dist, points, log_tau, targets: _Targets, gen, config, burnin: bool) -> torch.Tensor:
    r"""Nickel-Kiela's reconstruction loss (NeurIPS 2017, eq. 6) on the directed closure: for sampled pairs
    ``(u, v)``, ``v`` an ancestor of ``u``, and ``config.negatives`` random nodes ``w`` that are not ancestors of
    ``u`` (nor ``u``; descendants are negatives), :math:`-\log\big(e^{-d(u,v)} / (e^{-d(u,v)} + \sum_w
    e^{-d(u,w)})\big)`."""
    pick = torch.randint(targets.pairs.shape[0], (config.edge_batch,), generator=gen)
    u, v = targets.pairs[pick, 1], targets.pairs[pick, 0]
    return _softmax_loss(dist, points, u, v, _negatives(targets, gen, config, burnin), targets.hypernyms)


LOSSES = {"stress": _stress_loss, "ranking": _ranking_loss, "hypernym": _hypernym_loss}


def _learning_rate(config: EmbedConfig, step: int) -> float:
    """``lr * burnin_lr_factor`` for the first ``burnin`` steps, then a cosine decay from ``lr`` to 0 over the rest."""
    if step < config.burnin:
        return config.lr * config.burnin_lr_factor
    t = (step - config.burnin) / max(config.steps - config.burnin, 1)
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * t))


def embed_tree(tree: Tree, tree_dist: np.ndarray, geometry: str, config: EmbedConfig = PRESETS["full"],
               progress: str | None = None) -> Embedding:
    """Embed ``tree`` (path lengths ``tree_dist: (n, n)``) in ``geometry``, one of ``GEOMETRIES``. With a
    ``progress`` label, a line ``label: step k/N, loss ...`` goes to stderr every 1000 steps (not at all for
    trainings of fewer than 1000 steps)."""
    if geometry not in GEOMETRIES:
        raise ValueError(f"unknown geometry {geometry!r}; expected one of {list(GEOMETRIES)}")
    if config.loss not in LOSSES:
        raise ValueError(f"unknown loss {config.loss!r}; expected one of {sorted(LOSSES)}")
    if not isinstance(config.burnin, int) or not 0 <= config.burnin <= config.steps:
        raise ValueError(f"burnin must be an int in [0, steps={config.steps}], got {config.burnin!r}")
    if not config.burnin_lr_factor > 0:
        raise ValueError(f"burnin_lr_factor must be > 0, got {config.burnin_lr_factor!r}")
    if tree_dist.shape != (tree.n, tree.n):
        raise ValueError(f"tree_dist must be ({tree.n}, {tree.n}) for {tree.name!r}, got {tree_dist.shape}")
    gen = torch.Generator().manual_seed(config.seed)
    init = config.init_norm * (2 * torch.rand(tree.n, config.dim, generator=gen) - 1)
    manifold, dist = _distance_fn(geometry)
    if manifold is None:
        points = torch.nn.Parameter(init)
    else:
        points = geoopt.ManifoldParameter(manifold.projx(init), manifold=manifold)
    log_tau = torch.nn.Parameter(torch.zeros(()))
    params = [points, log_tau] if config.loss == "stress" else [points]
    opt = geoopt.optim.RiemannianAdam(params, lr=config.lr)
    targets = _Targets.of(tree, tree_dist)
    loss_fn = LOSSES[config.loss]
    losses = []
    start = time.perf_counter()
    for step in range(config.steps):
        burnin = step < config.burnin
        for group in opt.param_groups:
            group["lr"] = _learning_rate(config, step)
        opt.zero_grad()
        loss = loss_fn(dist, points, log_tau, targets, gen, config, burnin)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if progress is not None and (step + 1) % 1000 == 0:
            print(f"{progress}: step {step + 1}/{config.steps}, loss {losses[-1]:.4f}, "
                  f"{time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - start
    tau = float(torch.exp(log_tau.detach())) if config.loss == "stress" else float("nan")
    return Embedding(geometry, points.detach().clone(), tau, seconds, losses)


def embedded_distances(emb: Embedding) -> torch.Tensor:
    """All-pairs distances ``(n, n)`` of the stored float32 points, evaluated in float64 (``c = 1`` balls)."""
    x = emb.points.double()
    if emb.geometry == "euclidean":
        return torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")
    return poincare.cdist(x, x, c=1.0)
