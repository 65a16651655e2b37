"""The encoders, with one parameter budget: node embeddings, a pre-norm transformer, a per-token logit.

``"poincare"``: embeddings are tangent vectors at the origin, mapped to the ball (``expmap0``), encoded by
:class:`hypgeo.nn.PoincareTransformer` (HNN++ layers, layer norm on the ball, Mobius residuals
``x (+)_c f(x)``), mapped back (``logmap0``) and scored by a linear head. ``"poincare-midpoint"``: the same with
gyromidpoint residuals ``mid_c(x, f(x))`` (:class:`hypgeo.nn.PoincareResidual`'s two forms). ``"euclidean"``: the same embeddings and head around
``torch.nn.TransformerEncoder`` (pre-norm, no dropout) of the same width, heads and feed-forward width. The
parameter counts differ only by the Poincare attention's inverse temperature (one scalar per layer).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo.nn import PoincareTransformer

__all__ = ["MODELS", "TokenScorer", "parameter_count"]

MODELS = ("poincare", "poincare-midpoint", "euclidean")
#: the residual form of each Poincare model
RESIDUAL = {"poincare": "add", "poincare-midpoint": "midpoint"}


class TokenScorer(nn.Module):
    """``ids: (B, N)`` int64 node ids (token 0 the query) -> logits ``(B, N)``: is token j an ancestor of token 0.

    Args:
        model: ``"poincare"``, ``"poincare-midpoint"`` or ``"euclidean"``.
        nodes: number of node ids.
        dim, depth, heads, ffn_dim: the encoder's width, layers, heads and feed-forward width.
    """

    def __init__(self, model: str, nodes: int, dim: int = 16, depth: int = 2, heads: int = 2, ffn_dim: int = 32) -> None:
        super().__init__()
        if model not in MODELS:
            raise ValueError(f"unknown model {model!r}; expected one of {list(MODELS)}")
        self.model = model
        self.embed = nn.Embedding(nodes, dim)
        nn.init.normal_(self.embed.weight, std=0.5)
        self.query_flag = nn.Parameter(torch.zeros(dim))
        if model in RESIDUAL:
            self.encoder = PoincareTransformer(dim, depth, heads, ffn_dim=ffn_dim, residual=RESIDUAL[model])
        else:
            layer = nn.TransformerEncoderLayer(dim, heads, ffn_dim, dropout=0.0, batch_first=True, norm_first=True)
            self.encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.head = nn.Linear(dim, 1)

    def forward(self, ids: Tensor) -> Tensor:
        h = self.embed(ids)
        h = torch.cat([h[:, :1] + self.query_flag, h[:, 1:]], dim=1)
        if self.model in RESIDUAL:
            h = poincare.logmap0(self.encoder(poincare.expmap0(h)))
        else:
            h = self.encoder(h)
        return self.head(h).squeeze(-1).float()


def parameter_count(module: nn.Module) -> int:
    """Number of trainable numbers."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
