"""PointNet++ building blocks in pure PyTorch: sampling, grouping and set abstraction.

No compiled extension: farthest point sampling is a loop over the K centroids of one batched distance update
(no per-point Python loop), and the ball query is one batched distance matrix, a running count of the points
inside each ball and a binary search for the first ``nsample`` of them. Both run on CPU and GPU, on any batch
size, and never call ``.item()``.

Point sets are batch-first and channels-last: coordinates ``xyz: (B, N, 3)``, features ``feats: (B, N, C)``.
Neighbourhood search always runs in float32 with autocast disabled, so a bfloat16 autocast region around the
model changes the features, never which points are neighbours.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = [
    "farthest_point_sample",
    "ball_query",
    "gather_points",
    "SharedMLP",
    "SetAbstraction",
    "GroupAll",
]


def _check_xyz(xyz: torch.Tensor, name: str = "xyz") -> None:
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, N, 3), got {tuple(xyz.shape)}")


def farthest_point_sample(xyz: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of ``k`` points chosen by farthest point sampling, starting from point 0.

    Greedy rule: ``s_0 = 0`` and ``s_{j+1} = argmax_i min_{l <= j} ||x_i - x_{s_l}||`` (ties go to the lowest
    index), the order of the published CUDA kernel. A point set stored in farthest-point order therefore
    returns ``0, 1, ..., k-1``.

    Args:
        xyz: (B, N, 3) coordinates.
        k: number of centroids, 1 <= k <= N.

    Returns:
        (B, k) int64 indices into the N points.
    """
    _check_xyz(xyz)
    batch, n, _ = xyz.shape
    if not 1 <= k <= n:
        raise ValueError(f"farthest_point_sample needs 1 <= k <= N = {n}, got k = {k}")
    with torch.autocast(xyz.device.type, enabled=False):
        planar = xyz.detach().float().transpose(1, 2).contiguous()  # (B, 3, N): reductions over a short axis
        nearest = torch.full((batch, 1, n), float("inf"), device=xyz.device)
        diff, dist = torch.empty_like(planar), torch.empty_like(nearest)
        current = torch.zeros(batch, 1, 1, dtype=torch.long, device=xyz.device)
        chosen = [current]
        # six ops per centroid, into preallocated buffers: the loop is bound by dispatch, not arithmetic
        for _ in range(k - 1):
            torch.sub(planar, planar.gather(2, current.expand(batch, 3, 1)), out=diff)
            diff.square_()
            torch.sum(diff, 1, keepdim=True, out=dist)
            torch.minimum(nearest, dist, out=nearest)
            current = nearest.argmax(-1, keepdim=True)
            chosen.append(current)
        return torch.cat(chosen, dim=2).view(batch, k)


def ball_query(xyz: torch.Tensor, centroids: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """Up to ``nsample`` neighbours of each centroid within ``radius``, in index order.

    As the published (VoteNet-style) CUDA kernel: for each centroid, the FIRST ``nsample`` points ``i`` (by
    increasing index) with ``||x_i - c|| < radius``, not the nearest ones; when fewer are found, the list is
    padded with the first one found. A centroid with no point inside the radius gets index 0 everywhere
    (the kernel's initial value); centroids drawn from ``xyz`` always find themselves.

    Args:
        xyz: (B, N, 3) points.
        centroids: (B, K, 3) query centres.
        radius: ball radius, in the units of ``xyz``; > 0.
        nsample: neighbours per centroid, 1 <= nsample <= N.

    Returns:
        (B, K, nsample) int64 indices into the N points.
    """
    _check_xyz(xyz)
    _check_xyz(centroids, "centroids")
    if centroids.shape[0] != xyz.shape[0]:
        raise ValueError(f"batch sizes differ: xyz {tuple(xyz.shape)}, centroids {tuple(centroids.shape)}")
    n = xyz.shape[1]
    if not radius > 0:
        raise ValueError(f"ball_query radius must be > 0, got {radius}")
    if not 1 <= nsample <= n:
        raise ValueError(f"ball_query needs 1 <= nsample <= N = {n}, got nsample = {nsample}")
    with torch.autocast(xyz.device.type, enabled=False):
        x = xyz.detach().float().transpose(1, 2).contiguous()  # (B, 3, N)
        c = centroids.detach().float().transpose(1, 2).contiguous()  # (B, 3, K)
        # On CPU the (B, K, N) planes are memory-bound: cut the centroids into chunks whose planes stay in
        # cache (about 2x faster for 384 x 4096); a GPU takes them in one piece.
        chunk = c.shape[2] if xyz.device.type != "cpu" else max(1, _CACHE_ELEMENTS // (x.shape[0] * n))
        parts = [_first_inside(x, c[:, :, i : i + chunk], radius, nsample) for i in range(0, c.shape[2], chunk)]
        first = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
        pad = torch.where(first[..., :1] == n, 0, first[..., :1])
        return torch.where(first == n, pad, first)


#: elements of one (B, K_chunk, N) distance plane in the CPU ball query (float32: 512 KiB)
_CACHE_ELEMENTS = 131072


def _first_inside(x: torch.Tensor, c: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """Indices (B, K, nsample) of the first points inside each ball, n where fewer; ``x: (B, 3, N)``, ``c: (B, 3, K)``.

    Squared distances are exact differences, one coordinate at a time: the |c|^2 + |x|^2 - 2 c.x expansion is
    faster but its rounding (about 1e-3 m^2 at 100 m from the origin) can lose a centroid's own point from a
    small ball. Then rank[i] = the number of points inside up to and including i; the j-th point inside is the
    first i with rank[i] >= j (a binary search per j), and n when fewer than j are inside.
    """
    n = x.shape[2]
    dist2 = torch.sub(c[:, 0, :, None], x[:, 0, None, :]).square_()  # (B, K, N)
    for k in (1, 2):
        diff = torch.sub(c[:, k, :, None], x[:, k, None, :])
        dist2.addcmul_(diff, diff)
    count_dtype = torch.int16 if n < 2**15 else torch.int32
    rank = (dist2 < radius * radius).cumsum(-1, dtype=count_dtype)
    wanted = torch.arange(1, nsample + 1, dtype=count_dtype, device=x.device)
    return torch.searchsorted(rank, wanted.expand(*rank.shape[:-1], nsample).contiguous())


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values[b, index[b, ...]]`` for every batch element.

    Args:
        values: (B, N, C).
        index: (B, *S) int64 indices into N.

    Returns:
        (B, *S, C).
    """
    batch, n, channels = values.shape
    if index.shape[0] != batch:
        raise ValueError(f"batch sizes differ: values {tuple(values.shape)}, index {tuple(index.shape)}")
    offset = (torch.arange(batch, device=index.device) * n).view(batch, *([1] * (index.dim() - 1)))
    flat = values.reshape(batch * n, channels).index_select(0, (index + offset).reshape(-1))
    return flat.view(*index.shape, channels)


class SharedMLP(nn.Module):
    """Point-wise MLP: ``x -> ReLU(BN(x W_1)) -> ... -> ReLU(BN(x W_L))`` on the last axis.

    The 1x1 convolutions of PointNet++ written as linear layers on channels-last tensors (one matmul each);
    the batch norm statistics run over every leading position.

    For inference, :meth:`fold_batch_norm` folds each batch norm, with its running statistics an affine map
    ``gamma (y - mu) / sqrt(var + eps) + beta``, into its linear map once: ``W' = diag(s) W``, ``b' = beta - mu s``
    with ``s = gamma / sqrt(var + eps)``, one matmul pass instead of two (the same result up to rounding). A folded
    layer uses its folded map where there are more positions than input channels and keeps the batch norm where
    there are fewer (the group-all and node MLPs of 64 nodes): the rule the recorded evaluations were computed
    with, which switching those layers to their folded maps would change in the last bits. ``train()`` and loading
    a state dict drop the folded copies; an unfolded MLP in eval mode runs its batch norms. The folded copies are
    non-persistent buffers: ``.to()`` moves them, the state dict leaves them out.

    Args:
        in_dim: input channels C_in.
        widths: output channels of each layer.

    Shapes: ``x: (..., C_in) -> (..., widths[-1])``.
    """

    def __init__(self, in_dim: int, widths: tuple[int, ...]):
        super().__init__()
        if not widths:
            raise ValueError("SharedMLP needs at least one layer width")
        dims = (in_dim, *widths)
        self.linears = nn.ModuleList(nn.Linear(a, b, bias=False) for a, b in zip(dims[:-1], dims[1:]))
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in widths)
        self.out_dim = widths[-1]
        for i in range(len(widths)):  # set by fold_batch_norm: W' (C_out, C_in) and b' (C_out,) of layer i
            self.register_buffer(f"folded_weight{i}", None, persistent=False)
            self.register_buffer(f"folded_bias{i}", None, persistent=False)

    @property
    def folded(self) -> bool:
        """Whether :meth:`fold_batch_norm` has folded the batch norms (and nothing has dropped them since)."""
        return self.folded_weight0 is not None

    @torch.no_grad()
    def fold_batch_norm(self) -> "SharedMLP":
        """Fold every layer's batch norm (its running statistics, its affine weights) into the layer's linear map,
        once (see the class docstring); an MLP already folded is left as it is. Returns ``self``.

        Raises:
            RuntimeError: the MLP is in training mode (its batch norms use the batch's statistics, not the
                running ones).
        """
        if self.training:
            raise RuntimeError("SharedMLP.fold_batch_norm needs eval mode (call .eval() first): in training mode "
                               "the batch norms use each batch's statistics")
        if self.folded:
            return self
        for i, (linear, norm) in enumerate(zip(self.linears, self.norms)):
            scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
            setattr(self, f"folded_weight{i}", linear.weight * scale[:, None])
            setattr(self, f"folded_bias{i}", norm.bias - norm.running_mean * scale)
        return self

    def _unfold(self) -> None:
        for i in range(len(self.linears)):
            setattr(self, f"folded_weight{i}", None)
            setattr(self, f"folded_bias{i}", None)

    def train(self, mode: bool = True) -> "SharedMLP":
        if mode:  # the weights are about to change: the folded copies would go stale
            self._unfold()
        return super().train(mode)

    def _load_from_state_dict(self, *args, **kwargs) -> None:
        self._unfold()  # new weights: fold them again when asked
        super()._load_from_state_dict(*args, **kwargs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        folded = self.folded and not self.training
        if folded and torch.is_grad_enabled() and self.linears[0].weight.requires_grad:
            raise RuntimeError("this SharedMLP's batch norms are folded for inference (fold_batch_norm) and carry "
                               "no gradient: run it under torch.no_grad() / torch.inference_mode(), or call "
                               ".train() to unfold it")
        for i, (linear, norm) in enumerate(zip(self.linears, self.norms)):
            if folded and x.shape[0] > linear.in_features:
                weight, bias = getattr(self, f"folded_weight{i}"), getattr(self, f"folded_bias{i}")
                x = torch.relu_(nn.functional.linear(x, weight, bias))
            else:
                x = torch.relu_(norm(linear(x)))
        return x.view(*lead, self.out_dim)


class SetAbstraction(nn.Module):
    """One PointNet++ set abstraction (SA) layer, single scale.

    Sample K centroids (farthest point sampling, or the first K points when the input is already stored in
    farthest-point order), group the first ``nsample`` points within ``radius`` of each (ball query), encode
    each neighbour as ``[x_j - c, f_j]`` with a shared MLP and max-pool over the neighbourhood:

        P_c = max_{j in ball(c)} MLP([x_j - c, f_j])

    Offsets stay in the units of the points (not divided by the radius), as the published code.

    Args:
        num_centroids: K.
        radius: ball radius in the units of the points (metres in this project).
        nsample: neighbours per centroid.
        in_dim: feature channels C of the input points (0 for bare coordinates).
        widths: shared MLP widths; the output has ``widths[-1]`` channels.
        sampling: "fps" or "prefix" (take points 0..K-1: identical to FPS on a farthest-point-ordered input,
            and free).

    Shapes: ``xyz: (B, N, 3)``, ``feats: (B, N, C)`` or None -> ``(B, K, 3)``, ``(B, K, widths[-1])``.
    """

    def __init__(
        self,
        num_centroids: int,
        radius: float,
        nsample: int,
        in_dim: int,
        widths: tuple[int, ...],
        sampling: str = "fps",
    ):
        super().__init__()
        if sampling not in ("fps", "prefix"):
            raise ValueError(f"sampling must be 'fps' or 'prefix', got {sampling!r}")
        self.num_centroids, self.radius, self.nsample, self.sampling = num_centroids, radius, nsample, sampling
        self.mlp = SharedMLP(in_dim + 3, widths)
        self.out_dim = self.mlp.out_dim

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        _check_xyz(xyz)
        if xyz.shape[1] < self.num_centroids:
            raise ValueError(f"SetAbstraction needs at least {self.num_centroids} points, got {xyz.shape[1]}")
        if self.sampling == "fps":
            centroids = gather_points(xyz, farthest_point_sample(xyz, self.num_centroids))
        else:
            centroids = xyz[:, : self.num_centroids]
        neighbours = ball_query(xyz, centroids, self.radius, self.nsample)  # (B, K, S)
        grouped = gather_points(xyz, neighbours) - centroids.unsqueeze(2)  # (B, K, S, 3)
        if feats is not None:
            grouped = torch.cat([grouped.to(feats.dtype), gather_points(feats, neighbours)], dim=-1)
        return centroids, self.mlp(grouped).amax(dim=2)


class GroupAll(nn.Module):
    """The group-all stage: a shared MLP over every node's ``[x_i, f_i]``, without pooling.

    Shapes: ``xyz: (B, N, 3)``, ``feats: (B, N, C)`` -> ``(B, N, widths[-1])``.
    """

    def __init__(self, in_dim: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = SharedMLP(in_dim + 3, widths)
        self.out_dim = self.mlp.out_dim

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([xyz.to(feats.dtype), feats], dim=-1))
