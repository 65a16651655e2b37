"""HypLiLoc (Wang et al., CVPR 2023), assembled as the paper's Figure 2, in the order the data flows.

    points (B, N, 3) --PointBackbone--> F^3D (B, 64, C) ----------------+--> head "3d"
    image (B, C_in, H, W) --ProjectionBranch--> F^sph (B, 23, C) ------+--> head "sph"
                     merge (eq. merge) -> F (B, 89, C) -> FFB x L -> F --> head "fused" -> (t, log q)

Every head pools its nodes and regresses ``t`` and ``log q`` (eq. regression); training supervises all of them
(``hypliloc.loss.PoseLoss``), inference uses the fused head. A single-modality variant has no fusion and
answers with its own head.

The network is built of plain modules; the speed-ups that compute the same function are explicit calls:
:meth:`HypLiLoc.use_fast_kernels` (training and inference) and :meth:`HypLiLoc.fuse_for_inference`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from hypliloc.model import speedups
from hypliloc.model.backbone3d import PointBackbone
from hypliloc.model.config import ModelConfig, get_config
from hypliloc.model.fusion import FeatureFusionBlock, merge
from hypliloc.model.heads import PoseHead
from hypliloc.model.spherical import ProjectionBranch

__all__ = ["HypLiLoc", "build_model"]


class HypLiLoc(nn.Module):
    """The HypLiLoc network for one :class:`ModelConfig` (any ablation variant).

    ``forward(points (B, N, 3), image (B, C, H, W), bev=None)`` returns ``{"t": (B, 3), "q": (B, 3),
    "heads": {name: {"t", "q"}}}``: ``t`` the translation, ``q`` the log-quaternion, from the fused head (or
    the only head of a single-modality variant); ``heads`` holds "3d", "sph", "bev" for the modalities in use
    and "fused" when there are two or more. Inputs of modalities the variant does not use may be None. A variant
    with a BEV but no spherical branch takes its BEV image from ``bev``, or when that is None, from ``image`` (as
    the dataset delivers it).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config
        self.backbones = nn.ModuleDict()
        for m in c.modalities:
            if m == "3d":
                self.backbones[m] = PointBackbone(c)
            else:
                shape = c.image_shape if m == "sph" else c.bev_shape
                self.backbones[m] = ProjectionBranch(shape[0], c.resnet_blocks, c.resnet_width, c.pretrained)
        self.blocks = nn.ModuleList()
        if c.fused:
            for i in range(c.fusion_blocks):
                published = c.fusion_layout == "published"
                self.blocks.append(
                    FeatureFusionBlock(
                        c, c.modalities, modal_stage=not (published and i == c.fusion_blocks - 1),
                        normalise=not published,
                    )
                )
        names = [*c.modalities, "fused"] if c.fused else list(c.modalities)
        self.heads = nn.ModuleDict({n: PoseHead(c.feature_dim, c.head_hidden, c.head_slope) for n in names})

    def use_fast_kernels(self) -> "HypLiLoc":
        """Replace, in place, the ResNet trunks' and basic blocks' convolutions by forms that compute the same
        function faster on the CPU, for training and inference: 3x3 kernels trimmed to the taps that meet data, the
        trunks in channels-last layout (:func:`hypliloc.model.speedups.use_fast_kernels`: the same parameters and
        state dict). ``hypliloc train``, ``evaluate`` and ``bench`` build their networks with them. Returns
        ``self``."""
        return speedups.use_fast_kernels(self)

    def fuse_for_inference(self) -> "HypLiLoc":
        """Set the network up for inference with fixed weights, in place: eval mode, :meth:`use_fast_kernels`, the
        point branch's batch norms folded into their linear maps once, the trimmed kernels cached
        (:func:`hypliloc.model.speedups.fuse_for_inference`); run it under ``torch.no_grad()`` or
        ``torch.inference_mode()``. ``train()`` undoes the folding and the caching. Returns ``self``."""
        return speedups.fuse_for_inference(self)

    def _check(self, name: str, x: torch.Tensor | None, shape: tuple[int, ...], dtype: torch.dtype) -> None:
        if x is None:
            raise ValueError(f"this HypLiLoc variant uses {name}, expected a tensor (B, {', '.join(map(str, shape))})")
        if x.dim() != len(shape) + 1 or tuple(x.shape[1:]) != tuple(shape):
            raise ValueError(
                f"{name} must have shape (B, {', '.join(map(str, shape))}) for this model, got {tuple(x.shape)}"
            )
        if x.dtype != dtype:
            raise ValueError(f"{name} has dtype {x.dtype}; the model's parameters are {dtype} (use autocast for bf16)")

    def forward(
        self, points: torch.Tensor | None, image: torch.Tensor | None, bev: torch.Tensor | None = None
    ) -> dict[str, Any]:
        c = self.config
        if c.use_bev and not c.use_sph and bev is None:
            bev = image  # the dataset's convention: "image" holds the BEV image when it is the only image
        inputs = {"3d": points, "sph": image, "bev": bev}
        shapes = {"3d": (c.num_points, 3), "sph": c.image_shape, "bev": c.bev_shape}
        dtype = next(self.heads.parameters()).dtype
        batch = None
        nodes, grids = [], []
        for m in c.modalities:
            x = inputs[m]
            self._check({"3d": "points", "sph": "image", "bev": "bev"}[m], x, shapes[m], dtype)
            if batch is not None and x.shape[0] != batch:
                raise ValueError(f"inputs disagree on the batch size: {batch} and {x.shape[0]} ({m})")
            batch = x.shape[0]
            if m == "3d":
                nodes.append(self.backbones[m](x))
                grids.append(None)
            else:
                n, grid = self.backbones[m](x)
                nodes.append(n)
                grids.append(grid)
        heads = {m: self.heads[m](x) for m, x in zip(c.modalities, nodes)}
        if c.fused:
            counts = [x.shape[1] for x in nodes]
            raw = merge(nodes, normalise=False)
            fused = nn.functional.normalize(raw, dim=-1)  # eq. merge
            for block in self.blocks:
                fused, raw = block(fused, counts, grids, raw)
            heads["fused"] = self.heads["fused"](fused)
            final = heads["fused"]
        else:
            final = heads[c.modalities[0]]
        return {"t": final["t"], "q": final["q"], "heads": heads}


def build_model(preset: str = "paper", **overrides: Any) -> HypLiLoc:
    """A HypLiLoc network for the preset ``preset`` ("paper" or "tiny") with field ``overrides``.

    Raises:
        ValueError: unknown preset, unknown field, or a bad value (the message names it).
        FileNotFoundError: ``pretrained`` names a file that does not exist.
    """
    return HypLiLoc(get_config(preset, **overrides))
