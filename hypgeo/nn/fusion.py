r"""Space-specific interaction of HypLiLoc (Sec. 3.4): attention in Euclidean and hyperbolic space, fused.

.. math::
    F^{E} = F, \qquad F^{H} = \exp^c_0(F), \qquad
    F^{space} = w^{E}\, \mathrm{GA}_E(F^{E}) + w^{H}\, \mathrm{GA}_H(F^{H}),

with ``GA`` the metric attention of eq. (AMk) and :math:`w^E, w^H` learnable weights (starting at 1, as in the
published code).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hypgeo.nn.attention import AttentionStyle, HyperbolicAttention, MetricAttention
from hypgeo.nn.maps import FromPoincare, ToPoincare

__all__ = ["DualSpaceAttention", "HYPERBOLIC_BRANCHES"]

#: the forms ``hyperbolic`` of ``DualSpaceAttention`` accepts (see its docstring)
HYPERBOLIC_BRANCHES = ("ball_coordinates", "geodesic")


class DualSpaceAttention(nn.Module):
    r"""The paper's space-specific interaction: a Euclidean and a hyperbolic attention branch, summed with weights.

    Branches:

    - Euclidean: ``MetricAttention`` on ``F``.
    - Hyperbolic, ``hyperbolic="ball_coordinates"`` (the HypLiLoc authors' code): ``F^H = proj(exp_0^c(F))`` and
      ``MetricAttention`` applied to the ball coordinates as if they were Euclidean; no log map back.
    - Hyperbolic, ``hyperbolic="geodesic"``: ``HyperbolicAttention`` on ``F^H`` (distance scores, gyromidpoint),
      mapped back with ``log_0^c`` so both branches add in the same (tangent) space.

    The branch's sub-layers (``to_ball``, and for ``"geodesic"`` the attention and ``from_ball``) hold one
    ``Curvature`` object between them, so a learnable ``c`` is the same number in the exp map, the distances and the
    log map, and moves in all of them at once (each sub-layer's ``state_dict`` keys stay as they were).

    Args:
        dim: node width ``C``.
        heads: attention heads; must divide ``dim``.
        c: curvature of the hyperbolic branch, > 0 (the published code uses 0.1).
        metric: passed to every ``MetricAttention`` (see there), as are the next three.
        metric_init: the start of ``M`` (None: the one ``metric`` can start from).
        share_metric: one ``M`` for all heads, or one per head.
        style: what surrounds the attention product; ``"layernorm_relu"`` is the authors' LayerNorm + ReLU.
        hyperbolic: ``"ball_coordinates"`` or ``"geodesic"``.
        clip_r: feature clipping radius of the ``ToPoincare`` map into the ball (None: no clipping).
        max_radius: projection radius of that map (None: the dtype's default boundary).
        learnable_c: learn ``c`` (as ``softplus(isp_c)``, starting at ``c``), shared by the branch's sub-layers.
        euclidean_branch: False drops the Euclidean branch (the paper's "w/o Euclidean" ablation).
        hyperbolic_branch: False drops the hyperbolic branch ("w/o hyperbolic"); at least one branch must stay.

    ``branch_weights`` holds :math:`(w^E, w^H)` (only the weights of the branches in use), initialised to ones.

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool, ``ball_x: (B, N, C)`` or None -> ``(B, N, C)``.
    ``ball_x``, when given, is what the hyperbolic branch maps into the ball instead of ``x`` (e.g. the nodes
    before an l2 normalisation that ``x`` went through, so that ``exp_0`` sees their norms).
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        c: float = 0.1,
        *,
        metric: str | None = "free",
        metric_init: str | None = None,
        share_metric: bool = True,
        style: str | AttentionStyle = "plain",
        hyperbolic: str = "ball_coordinates",
        clip_r: float | None = None,
        max_radius: float | None = None,
        learnable_c: bool = False,
        euclidean_branch: bool = True,
        hyperbolic_branch: bool = True,
    ) -> None:
        super().__init__()
        if hyperbolic not in HYPERBOLIC_BRANCHES:
            raise ValueError(f"unknown hyperbolic branch {hyperbolic!r}; expected one of {list(HYPERBOLIC_BRANCHES)}")
        if not (euclidean_branch or hyperbolic_branch):
            raise ValueError("euclidean_branch=False and hyperbolic_branch=False leave no branch; keep at least one")
        self.hyperbolic_mode = hyperbolic

        def metric_attention() -> MetricAttention:
            return MetricAttention(
                dim, heads, metric=metric, metric_init=metric_init, share_metric=share_metric, style=style
            )

        self.euclidean = metric_attention() if euclidean_branch else None
        self.to_ball = (
            ToPoincare(c, learnable_c=learnable_c, clip_r=clip_r, max_radius=max_radius) if hyperbolic_branch else None
        )
        self.hyperbolic: nn.Module | None = None
        self.from_ball = None
        if hyperbolic_branch:
            if hyperbolic == "ball_coordinates":
                self.hyperbolic = metric_attention()
            else:
                self.hyperbolic = HyperbolicAttention(dim, heads, c)
                self.from_ball = FromPoincare(c)
                self.hyperbolic.curvature = self.to_ball.curvature  # one c for the whole branch (class docstring)
                self.from_ball.curvature = self.to_ball.curvature
        self.branch_weights = nn.Parameter(torch.ones(int(euclidean_branch) + int(hyperbolic_branch)))

    @property
    def c(self) -> float | Tensor | None:
        """The hyperbolic branch's current curvature (None without that branch)."""
        return None if self.to_ball is None else self.to_ball.c

    def forward(self, x: Tensor, mask: Tensor | None = None, ball_x: Tensor | None = None) -> Tensor:
        if ball_x is not None and ball_x.shape != x.shape:
            raise ValueError(f"ball_x has shape {tuple(ball_x.shape)}, expected x's {tuple(x.shape)}")
        branches = []
        if self.euclidean is not None:
            branches.append(self.euclidean(x, mask=mask))
        if self.hyperbolic is not None:
            h = self.hyperbolic(self.to_ball(x if ball_x is None else ball_x), mask=mask)
            if self.from_ball is not None:
                h = self.from_ball(h)
            branches.append(h)
        out = self.branch_weights[0] * branches[0]
        if len(branches) == 2:
            out = out + self.branch_weights[1] * branches[1]
        return out

    def extra_repr(self) -> str:
        learnable = self.to_ball is not None and self.to_ball.curvature.learnable
        return f"hyperbolic={self.hyperbolic_mode!r}" + (", learnable_c=True" if learnable else "")
