"""The HypLiLoc training loss (paper section 3.4): all regression heads, with learnable weights lambda, gamma.

    L = (sum_h ||t_h - t*||) e^{-lambda} + lambda + (sum_h ||r_h - r*||) e^{-gamma} + gamma

over the heads h present in the model output (3D, projection and fused for the full model), with r the
log-quaternion. Option ``antipodal``: the rotation error of each sample is the smaller of ``||r_h - r*||`` and
``||r_h - r*'||`` with ``r*' = r* - pi r* / |r*|`` the log of ``-q*``, the same rotation (see :func:`antipodal_log`).
lambda and gamma are a single pair shared by all heads and added once, as the paper writes
it (the published code adds them once per head; at the optimum that only shifts lambda, gamma by log of the
head count).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PoseLoss", "antipodal_log"]


def antipodal_log(u: torch.Tensor) -> torch.Tensor:
    """``log(-q)`` for log-quaternions ``u = log q: (..., 3)`` with ``|u| <= pi/2``: ``u - pi u / |u|``.

    ``q = (cos|u|, sin|u| u/|u|)`` and ``-q`` are one rotation. The targets keep ``w >= 0`` (``|u| <= pi/2``), which
    cuts the rotations at a half turn: two headings just either side of 180 deg have targets ``+-(pi/2) n``, as far
    apart as the targets can be. ``-q`` has ``w <= 0`` and log ``u - pi u / |u|`` (norm ``pi - |u|``), which is next
    to the other side's target, so scoring a prediction against the nearer of the two removes the cut. ``u = 0`` (the
    identity, whose antipode is a full turn about any axis) has no single such log: it is returned unchanged, so the
    loss there is the plain one.
    """
    norm = torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    scale = torch.where(norm > 1e-12, torch.pi / norm.clamp_min(1e-12), torch.zeros_like(norm))
    return u - u * scale


class PoseLoss(nn.Module):
    """Pose loss with learnable homoscedastic weights (Kendall et al.), summed over every head of the output.

    Norm: the L1 error, the mean absolute difference over batch and the three coordinates
    (``torch.nn.functional.l1_loss``), as the published code and its PointLoc/AtLoc lineage do: it is robust
    to the large outlier errors early in training, and the published initial values ``sx = 0, sq = -3``
    were tuned with it.

    Args:
        sx_init: initial lambda (translation weight is e^{-lambda}).
        sq_init: initial gamma (rotation weight is e^{-gamma}).
        antipodal: score each rotation against the nearer of ``log q*`` and ``log(-q*)`` (per sample, by the same
            L1 norm); False is the paper's loss.

    ``forward(output, t_target (B, 3), q_target (B, 3)) -> (loss, logs)``: ``output`` is the model's dict, whose
    ``"heads"`` maps head names to ``{"t": (B, 3), "q": (B, 3)}``. ``logs`` holds floats: ``loss``, ``sx``,
    ``sq`` and per head ``t_l1/<head>``, ``q_l1/<head>``.
    """

    def __init__(self, sx_init: float = 0.0, sq_init: float = -3.0, antipodal: bool = False):
        super().__init__()
        self.antipodal = bool(antipodal)
        self.sx = nn.Parameter(torch.tensor(float(sx_init)))
        self.sq = nn.Parameter(torch.tensor(float(sq_init)))

    def forward(
        self, output: dict, t_target: torch.Tensor, q_target: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float]]:
        heads = output.get("heads") if isinstance(output, dict) else None
        if not heads:
            raise ValueError("PoseLoss needs the model output dict with a non-empty 'heads' entry")
        for name, target in (("t_target", t_target), ("q_target", q_target)):
            if target.dim() != 2 or target.shape[1] != 3:
                raise ValueError(f"{name} must have shape (B, 3), got {tuple(target.shape)}")
        names = sorted(heads)
        q_alt = antipodal_log(q_target.float()) if self.antipodal else None
        t_err, q_err = [], []
        for name in names:
            t, q = heads[name]["t"], heads[name]["q"]
            if t.shape != t_target.shape or q.shape != q_target.shape:
                raise ValueError(
                    f"head {name!r} predicts t {tuple(t.shape)}, q {tuple(q.shape)}; "
                    f"targets are {tuple(t_target.shape)}, {tuple(q_target.shape)}"
                )
            t_err.append(nn.functional.l1_loss(t.float(), t_target.float()))
            if q_alt is None:
                q_err.append(nn.functional.l1_loss(q.float(), q_target.float()))
            else:  # per sample the nearer target, then the mean over batch and coordinates as l1_loss
                q32 = q.float()
                near = (q32 - q_target.float()).abs().mean(-1)
                far = (q32 - q_alt).abs().mean(-1)
                q_err.append(torch.minimum(near, far).mean())
        t_sum, q_sum = torch.stack(t_err).sum(), torch.stack(q_err).sum()
        loss = t_sum * torch.exp(-self.sx) + self.sx + q_sum * torch.exp(-self.sq) + self.sq
        values = torch.cat([torch.stack([loss, self.sx, self.sq]), torch.stack(t_err), torch.stack(q_err)])
        values = values.detach().tolist()
        logs = {"loss": values[0], "sx": values[1], "sq": values[2]}
        for i, name in enumerate(names):
            logs[f"t_l1/{name}"] = values[3 + i]
            logs[f"q_l1/{name}"] = values[3 + len(names) + i]
        return loss, logs
