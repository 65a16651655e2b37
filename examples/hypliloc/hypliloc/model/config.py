"""The model configuration: one frozen dataclass, the named presets, and the paper's ablation rows.

The network's knobs live here; the training run's are :mod:`hypliloc.config` (``TrainConfig``).

Every architecture knob of :class:`HypLiLoc` is a field of :class:`ModelConfig`. Where the paper
(Wang et al., CVPR 2023, Sec. 3-4) states a choice, the ``paper`` preset follows it; where it is silent, the
preset takes the published code's choice, and the other choice is a field. Lengths are in the units of the
points, which are METRES in this project: the published radii 0.2 / 0.4 belong to the authors' normalised
point units, so the defaults here are 4 m and 8 m (the radii PosePN++ uses on raw metres).

``ABLATIONS`` maps the rows of the paper's Tables 3-5 (and the supplement's hyperbolic-branch option) to field
overrides; ``ModelConfig.variant(name)`` applies one.

The paper's attention and embedding are general layers of ``hypgeo.nn``, and these fields choose their settings:

- GA (Sec. 3.2, eqs. FC and Ak: ``P_k = P W_k + b_k``, ``A_k = softmax(P_k P_k^T)``, heads concatenated) is
  ``hypgeo.nn.GraphAttention``; the GA with the learnable metric (eq. AMk, ``softmax(P_k M P_k^T)``) is
  ``hypgeo.nn.MetricAttention``. The equations as printed have no scaling and nothing around the product (the
  ``"plain"`` style, ``attention_style="paper"``); the published code puts LayerNorm then ReLU after each
  attention (``"layernorm_relu"``, ``attention_style="published"``).
- The constraints on M are the rows of Table 4 (``metric``; "free" is the paper's best). The published code starts
  M at zeros (``metric_init``) and shares one M among the heads (``MetricAttention``'s default
  ``share_metric=True``, which the model keeps).
- The hyperbolic embedding (Sec. 3.3) is ``exp_0^c`` (``hypgeo.nn.ToPoincare``) at c = 0.1 (``curvature``, the
  published code's). The published code also projects exp_0^c(F) to Euclidean norm ``(1 - 1e-3)/sqrt(c)``
  (``ToPoincare(max_radius=2 artanh(1 - 1e-3)/sqrt(c))``); the model keeps the dtype's default boundary. The two
  agree on nodes of norm at most ``artanh(1 - 1e-3)/sqrt(c)``, about 12.0 at c = 0.1 (an l2-normalised node lands
  at ``sqrt(c) |exp_0^c(F)| = tanh(sqrt(0.1))``, about 0.306), and differ on longer ones.
- The space-specific interaction (Sec. 3.4, ``F^space = w^E GA_E(F) + w^H GA_H(exp_0^c(F))``) is
  ``hypgeo.nn.DualSpaceAttention``: the paper's and the published code's hyperbolic branch is metric attention on
  the coordinates of exp_0^c(F) (``hyperbolic="paper"``, the ``"ball_coordinates"`` branch), and ``w^E, w^H``
  are learnable and start at 1, as in the published code. Dropping a branch is the "w/o Euclidean" /
  "w/o hyperbolic" row of Table 3 (``euclidean_branch``, ``hyperbolic_branch``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hypgeo.nn import METRIC_INITS, METRICS, default_metric_init
from hypliloc.model.resnet import output_size

__all__ = ["ModelConfig", "MODEL_PRESETS", "ABLATIONS", "MODALITIES", "DEFAULT_BEV_SHAPE", "ATTENTION_STYLE_PRESETS",
           "HYPERBOLIC_FORMS", "bev_shape_for", "get_config"]

#: the input modalities, in the order their nodes are merged (eq. merge)
MODALITIES = ("3d", "sph", "bev")
#: BEV image used when "bev" is switched on and no shape is given (the paper states none; the data default)
DEFAULT_BEV_SHAPE = (1, 256, 256)
#: ``attention_style`` -> the ``hypgeo.nn.ATTENTION_STYLES`` preset it builds: the paper's GA equations (Ak)/(AMk)
#: as printed are the bare product ("plain"); the published code puts LayerNorm then ReLU after it
ATTENTION_STYLE_PRESETS = {"paper": "plain", "published": "layernorm_relu", "transformer": "transformer"}
#: ``hyperbolic`` -> the ``hypgeo.nn.DualSpaceAttention`` branch it builds: the paper's (and the published code's)
#: metric attention on the coordinates of exp_0^c(F) ("ball_coordinates"), or hyperbolic attention ("geodesic")
HYPERBOLIC_FORMS = {"paper": "ball_coordinates", "geodesic": "geodesic"}


def bev_shape_for(modalities: tuple[str, ...], bev_shape: tuple[int, int, int] | None):
    """The BEV image shape of a configuration with ``modalities``: None without "bev"; else ``bev_shape``, or
    ``DEFAULT_BEV_SHAPE`` when none is given."""
    if "bev" not in modalities:
        return None
    return DEFAULT_BEV_SHAPE if bev_shape is None else bev_shape
_TUPLE_FIELDS = (
    "image_shape", "bev_shape", "modalities", "sa_centroids", "sa_radii", "sa_neighbours", "sa_mlps",
    "global_mlp", "node_mlp", "resnet_blocks", "head_hidden",
)


@dataclass(frozen=True)
class ModelConfig:
    """Every knob of the HypLiLoc network (Figure 2 of the paper), grouped by box.

    Inputs:
        num_points: points per scan N (paper 4096).
        image_shape: spherical projection image (C, H, W) (paper 1 x 32 x 720, the size of the published
            code's cropped 64 x 720 image; ``hypliloc.prepare.prepare_data`` makes its rows span the sensor's field
            of view).
        bev_shape: BEV image (C, H', W') when "bev" is in ``modalities``, else None.
        modalities: which inputs the model uses, a subset of ("3d", "sph", "bev") (Table 5).

    3D branch (PointNet++ with SAGA layers, Sec. 3.2; one entry per SA layer, L_3D = len(sa_centroids)):
        sampling: "fps" (farthest point sampling) or "prefix" (the first K points: identical to FPS when the
            points are stored in farthest-point order, at no cost).
        sa_centroids, sa_radii (metres), sa_neighbours, sa_mlps: the SA layers (paper: 384 / 4 m / 24 /
            64-64-128, then 64 / 8 m / 48 / 128-128-256).
        global_mlp: the group-all MLP over the last centroids (256-512-1024).
        node_mlp: the per-node MLP after it (512-256, BN + ReLU); a linear map then gives ``feature_dim``.
        graph_attention_3d: the GA layer after each SA layer (False: the "base model" of Table 3).
        ga_passes: applications of each GA layer with shared weights, outputs summed: 1 is the paper's
            single GA; 2 is the published code's ``g(x) + g(g(x))``.

    Spherical / BEV branch (Sec. 3.1):
        resnet_blocks, resnet_width: the ResNet trunk ((3, 4, 6, 3) and 64: ResNet34); its output width
            8 * resnet_width must equal ``feature_dim``.
        pretrained: path of a torchvision-format ImageNet ResNet state dict to load, or None.

    Fusion (Sec. 3.4):
        feature_dim: node width C of both modalities (512).
        heads: attention heads of every GA layer (8).
        attention_style: "paper" (eqs. Ak/AMk as printed), "published" (the code: LayerNorm + ReLU after
            each attention) or "transformer" (not HypLiLoc's: scaled scores, a residual and LayerNorm around
            each attention, for experiments); the ``hypgeo.nn.ATTENTION_STYLES`` preset each builds is
            ``ATTENTION_STYLE_PRESETS`` (``nn_attention_style``).
        fusion_blocks: L, the number of feature fusion blocks (2); 0 merges the modalities (eq. merge) and
            pools them without any interaction (the "+ spherical-projection backbone" row of Table 3).
        fusion_layout: "paper" (each block: space-specific + modal-specific interaction + merge, l2-normalised
            as eq. merge) or "published" (the code: L space-specific stages with a modal-specific stage only
            between them, and the later merges not re-normalised; about 5.8 M fewer parameters).
        metric: constraint on the learnable metric M of eq. AMk: "free", "symmetric", "positive_definite",
            "riemannian", or None (no M: plain GA, the "+ feature fusion block" row).
        metric_init: "zeros" (the code: attention starts uniform) or "identity" (required by the positive
            definite constraints); None (the default) takes the one the metric can start from
            (``hypgeo.nn.attention.default_metric_init``: zeros for "free" and "symmetric").
        curvature: c of the Poincare ball of the hyperbolic branch (0.1, as the code).
        hyperbolic: "paper" (GA on exp_0^c(F) coordinates) or "geodesic" (hyperbolic attention, log map back);
            ``HYPERBOLIC_FORMS`` names the ``hypgeo.nn.DualSpaceAttention`` branch (``nn_hyperbolic``).
        ball_input: what the hyperbolic branch maps with exp_0^c: "merged" (the block's input F, as the paper and
            the code: after eq. merge's l2 normalisation, so every node has norm 1) or "raw" (the same nodes
            before that normalisation, so exp_0 sees their norms; not the paper's, for the branch study of
            docs/results.md).
        learnable_curvature: learn c (starting at ``curvature``), one value per fusion block shared by its exp map,
            attention and log map (not the paper's, which fixes c = 0.1).
        euclidean_branch, hyperbolic_branch: the "w/o Euclidean" / "w/o hyperbolic" rows.

    Heads (Sec. 3.5):
        head_hidden: hidden widths of the t and log q MLPs (128, 64); head_slope: their LeakyReLU slope (0.2).
    """

    num_points: int = 4096
    image_shape: tuple[int, int, int] = (1, 32, 720)
    bev_shape: tuple[int, int, int] | None = None
    modalities: tuple[str, ...] = ("3d", "sph")
    sampling: str = "fps"
    sa_centroids: tuple[int, ...] = (384, 64)
    sa_radii: tuple[float, ...] = (4.0, 8.0)
    sa_neighbours: tuple[int, ...] = (24, 48)
    sa_mlps: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256))
    global_mlp: tuple[int, ...] = (256, 512, 1024)
    node_mlp: tuple[int, ...] = (512, 256)
    graph_attention_3d: bool = True
    ga_passes: int = 1
    resnet_blocks: tuple[int, int, int, int] = (3, 4, 6, 3)
    resnet_width: int = 64
    pretrained: str | None = None
    feature_dim: int = 512
    heads: int = 8
    attention_style: str = "paper"
    fusion_blocks: int = 2
    fusion_layout: str = "paper"
    metric: str | None = "free"
    metric_init: str | None = None
    curvature: float = 0.1
    hyperbolic: str = "paper"
    ball_input: str = "merged"
    learnable_curvature: bool = False
    euclidean_branch: bool = True
    hyperbolic_branch: bool = True
    head_hidden: tuple[int, ...] = (128, 64)
    head_slope: float = 0.2

    def __post_init__(self) -> None:
        for name in _TUPLE_FIELDS:  # lists (JSON, CLI) become tuples, so configs compare and hash
            value = getattr(self, name)
            if isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
                object.__setattr__(self, name, value)
        if self.metric_init is None:  # stored resolved, so equal networks compare (and serialise) equal
            object.__setattr__(self, "metric_init", default_metric_init(self.metric))
        self._validate()

    def _validate(self) -> None:
        def fail(name: str, why: str) -> None:
            raise ValueError(f"ModelConfig.{name} = {getattr(self, name)!r}: {why}")

        def positive_ints(name: str, values: Any, length: int | None = None) -> None:
            if not isinstance(values, tuple) or not all(isinstance(v, int) and v > 0 for v in values):
                fail(name, "expected a tuple of positive ints")
            if length is not None and len(values) != length:
                fail(name, f"expected {length} entries")

        mods = self.modalities
        if (not isinstance(mods, tuple) or not mods or any(m not in MODALITIES for m in mods)
                or len(set(mods)) != len(mods)):
            fail("modalities", f"expected a non-empty subset of {MODALITIES} without repeats")
        if not isinstance(self.num_points, int) or self.num_points < 1:
            fail("num_points", "expected a positive int")
        positive_ints("image_shape", self.image_shape, 3)
        if "bev" in mods:
            if self.bev_shape is None:
                fail("bev_shape", "'bev' is in modalities, so a BEV image shape (C, H, W) is needed")
            positive_ints("bev_shape", self.bev_shape, 3)
        elif self.bev_shape is not None:
            fail("bev_shape", "must be None unless 'bev' is in modalities")
        if self.sampling not in ("fps", "prefix"):
            fail("sampling", "expected 'fps' or 'prefix'")
        positive_ints("sa_centroids", self.sa_centroids)
        layers = len(self.sa_centroids)
        positive_ints("sa_neighbours", self.sa_neighbours, layers)
        if not isinstance(self.sa_radii, tuple) or len(self.sa_radii) != layers or not all(
            isinstance(r, (int, float)) and r > 0 for r in self.sa_radii
        ):
            fail("sa_radii", f"expected {layers} positive radii (metres), one per SA layer")
        if not isinstance(self.sa_mlps, tuple) or len(self.sa_mlps) != layers:
            fail("sa_mlps", f"expected {layers} MLP width tuples, one per SA layer")
        for widths in self.sa_mlps:
            positive_ints("sa_mlps", widths)
        if "3d" in mods:
            if self.sa_centroids[0] > self.num_points:
                fail("sa_centroids", f"the first SA layer samples more centroids than num_points = {self.num_points}")
            for i in range(layers):
                pool = self.num_points if i == 0 else self.sa_centroids[i - 1]
                if i > 0 and self.sa_centroids[i] > pool:
                    fail("sa_centroids", "each SA layer must sample at most the previous layer's centroids")
                if self.sa_neighbours[i] > pool:
                    fail("sa_neighbours", f"SA layer {i} asks for more neighbours than its {pool} input points")
        positive_ints("global_mlp", self.global_mlp)
        positive_ints("node_mlp", self.node_mlp)
        if not isinstance(self.ga_passes, int) or self.ga_passes < 1:
            fail("ga_passes", "expected an int >= 1")
        positive_ints("resnet_blocks", self.resnet_blocks, 4)
        if not isinstance(self.resnet_width, int) or self.resnet_width < 1:
            fail("resnet_width", "expected a positive int")
        if not isinstance(self.feature_dim, int) or self.feature_dim < 1:
            fail("feature_dim", "expected a positive int")
        if ("sph" in mods or "bev" in mods) and 8 * self.resnet_width != self.feature_dim:
            fail("resnet_width", f"the ResNet outputs 8 * resnet_width channels; feature_dim is {self.feature_dim}")
        if self.pretrained is not None and not isinstance(self.pretrained, str):
            fail("pretrained", "expected a file path or None")
        if not isinstance(self.heads, int) or self.heads < 1 or self.feature_dim % self.heads:
            fail("heads", f"expected a positive int dividing feature_dim = {self.feature_dim}")
        if self.graph_attention_3d:
            for i, widths in enumerate(self.sa_mlps):
                if widths[-1] % self.heads:
                    fail("heads", f"must divide the SA layer {i} width {widths[-1]} (graph attention heads)")
        if self.attention_style not in ATTENTION_STYLE_PRESETS:
            fail("attention_style", f"expected one of {sorted(ATTENTION_STYLE_PRESETS)}")
        if not isinstance(self.fusion_blocks, int) or self.fusion_blocks < 0:
            fail("fusion_blocks", "expected an int >= 0")
        if self.fusion_layout not in ("paper", "published"):
            fail("fusion_layout", "expected 'paper' or 'published'")
        if self.metric not in METRICS:
            fail("metric", f"expected one of {METRICS}")
        if self.metric_init not in METRIC_INITS:
            fail("metric_init", f"expected one of {METRIC_INITS}")
        needed = default_metric_init(self.metric)
        if needed != "zeros" and self.metric_init != needed:
            fail("metric_init", f"metric = {self.metric!r} cannot start from it; it needs {needed!r}")
        if not isinstance(self.curvature, (int, float)) or not self.curvature > 0:
            fail("curvature", "expected c > 0")
        if self.hyperbolic not in HYPERBOLIC_FORMS:
            fail("hyperbolic", f"expected one of {tuple(HYPERBOLIC_FORMS)}")
        if self.ball_input not in ("merged", "raw"):
            fail("ball_input", "expected 'merged' or 'raw'")
        if not isinstance(self.learnable_curvature, bool):
            fail("learnable_curvature", "expected True or False")
        if not (self.euclidean_branch or self.hyperbolic_branch):
            fail("hyperbolic_branch", "euclidean_branch and hyperbolic_branch cannot both be False")
        positive_ints("head_hidden", self.head_hidden)
        if not isinstance(self.head_slope, (int, float)) or self.head_slope < 0:
            fail("head_slope", "expected a slope >= 0")
        for name, shape in (("image_shape", self.image_shape), ("bev_shape", self.bev_shape)):
            if shape is not None and min(output_size(shape[1], shape[2])) < 1:
                fail(name, "too small for the stride-32 ResNet")

    # -- derived quantities -----------------------------------------------------------------------------------
    @property
    def use_3d(self) -> bool:
        return "3d" in self.modalities

    @property
    def use_sph(self) -> bool:
        return "sph" in self.modalities

    @property
    def use_bev(self) -> bool:
        return "bev" in self.modalities

    @property
    def nn_attention_style(self) -> str:
        """The ``hypgeo.nn`` attention style preset that ``attention_style`` names (``ATTENTION_STYLE_PRESETS``)."""
        return ATTENTION_STYLE_PRESETS[self.attention_style]

    @property
    def nn_hyperbolic(self) -> str:
        """The ``hypgeo.nn.DualSpaceAttention`` branch form that ``hyperbolic`` names (``HYPERBOLIC_FORMS``)."""
        return HYPERBOLIC_FORMS[self.hyperbolic]

    @property
    def fused(self) -> bool:
        """Whether the model merges modalities (two or more) and has the fused head."""
        return len(self.modalities) > 1

    def num_nodes(self) -> dict[str, int]:
        """Nodes per modality: the last SA layer's centroids, or the ResNet's output grid H' x W'."""
        nodes = {}
        for m in self.modalities:
            if m == "3d":
                nodes[m] = self.sa_centroids[-1]
            else:
                shape = self.image_shape if m == "sph" else self.bev_shape
                h, w = output_size(shape[1], shape[2])
                nodes[m] = h * w
        return nodes

    def variant(self, name: str) -> "ModelConfig":
        """This configuration with the ablation ``name`` (a key of ``ABLATIONS``) applied."""
        if name not in ABLATIONS:
            raise ValueError(f"unknown ablation {name!r}; choose from {sorted(ABLATIONS)}")
        overrides = dict(ABLATIONS[name])
        overrides["bev_shape"] = bev_shape_for(overrides.get("modalities", self.modalities), self.bev_shape)
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


MODEL_PRESETS: dict[str, ModelConfig] = {
    # The published fusion layout (the printed one is fusion_layout="paper"): with the paper layout the fused head
    # pools l2-normalised nodes, and on the simulated city its rotation error stayed at the constant pose's in every
    # run (1 and 4 epochs at lr 1e-3, 1 epoch at 3e-4 and at 1e-4: docs/runs/paper-preset, docs/runs/paper-lr),
    # while the published layout's fused head learned (75.1 m after 4 epochs at 1e-3, 27.5 m after 5 at 1e-4:
    # docs/runs/paper-preset, docs/runs/paper-long). Everything else is ModelConfig's defaults (the paper's).
    "paper": ModelConfig(fusion_layout="published"),
    # CPU-sized: about 0.93 M parameters; 1024 points, a 32 x 360 image (12 nodes), a ResNet18 of width 16.
    # The published fusion layout: with the paper layout the last merge l2-normalises, so the fused head pools unit
    # vectors (about 1/sqrt(C) per channel, ~20x less spread over scans than a branch head's input) and on the
    # simulated city its rotation error stayed at the constant predictor's for 30 epochs; the published layout's
    # last stage ends in LayerNorm + ReLU and its fused head learns rotation faster than the branch heads.
    # The radii are the paper preset's although 1024 points are 4x sparser (the SA2 balls hold ~2 points), and the
    # published GA (no residual) slows the 3D branch; radii 8 / 16 m with attention_style="transformer" lower its
    # head's error but not the fused head's (docs/results.md, "The 3D branch at this preset"). Neighbours 8 / 4: the
    # 4 m balls hold 6.9 of the 1024 points on average and the 8 m balls 2.3 centroids, so most of 16 slots repeat a
    # point already in the ball (a repeat changes no max-pool); 8 / 4 make a training step 1.31x faster
    # (examples/hypliloc/studies/train_speed.py --variants bf16 bf16+n16: 119 against 91 samples/s at batch 16, one thread); the
    # ablation study pins 16 / 16. Centroids by farthest point sampling (the default "fps"): training shuffles each
    # scan's points, so "prefix" would take a new random set of centroids every step, and the 3D branch could not
    # fit even 64 training scans that way (docs/runs/point-branch/fit-64.json). 64 / 16 centroids: a training step
    # costs two thirds of the CPU time of 128 / 32 (0.077 s against 0.117 s in float32, 0.064 s against 0.097 s in
    # bfloat16: docs/runs/train-speed/*-centroids.md), and in the demo's recipe the two met the demo's targets alike
    # (probes fps-c64-e10 and fps-e10, one seed each: docs/runs/demo-probes).
    "tiny": ModelConfig(
        num_points=1024,
        image_shape=(1, 32, 360),
        sa_centroids=(64, 16),
        sa_neighbours=(8, 4),
        sa_mlps=((32, 32, 64), (64, 64, 128)),
        global_mlp=(128, 256),
        node_mlp=(128,),
        resnet_blocks=(1, 1, 1, 1),
        resnet_width=16,
        feature_dim=128,
        heads=4,
        attention_style="published",
        fusion_layout="published",
        head_hidden=(64, 32),
    ),
}

#: the rows of the paper's Table 3 (modules), Table 4 (metric constraints), Table 5 (modalities), and the
#: hyperbolic-branch option, as overrides of a preset
ABLATIONS: dict[str, dict[str, Any]] = {
    "base": {"modalities": ("3d",), "graph_attention_3d": False},
    "+ga": {"modalities": ("3d",)},
    "+sph": {"modalities": ("3d", "sph"), "fusion_blocks": 0},
    "+fusion": {"metric": None},
    "+metric": {},
    "no_hyperbolic": {"hyperbolic_branch": False},
    "no_euclidean": {"euclidean_branch": False},
    "metric_none": {"metric": None},
    "metric_riemannian": {"metric": "riemannian", "metric_init": "identity"},
    "metric_positive_definite": {"metric": "positive_definite", "metric_init": "identity"},
    "metric_symmetric": {"metric": "symmetric"},
    "metric_free": {"metric": "free"},
    "3d": {"modalities": ("3d",)},
    "sph": {"modalities": ("sph",)},
    "bev": {"modalities": ("bev",)},
    "3d+sph": {"modalities": ("3d", "sph")},
    "3d+bev": {"modalities": ("3d", "bev")},
    "sph+bev": {"modalities": ("sph", "bev")},
    "3d+sph+bev": {"modalities": ("3d", "sph", "bev")},
    "geodesic": {"hyperbolic": "geodesic"},
}


def get_config(preset: str = "paper", **overrides: Any) -> ModelConfig:
    """The preset ``preset`` with ``overrides`` applied (``dataclasses.replace``) and validated.

    Switching "bev" on without a ``bev_shape`` uses ``DEFAULT_BEV_SHAPE``.

    Raises:
        ValueError: unknown preset, unknown field (named with the nearest field), a value of the wrong type (named
            with the type wanted, :func:`hypliloc.fieldcheck.check_fields`) or a bad value (named by ``ModelConfig``).
    """
    if preset not in MODEL_PRESETS:
        raise ValueError(f"unknown model preset {preset!r}; choose from {sorted(MODEL_PRESETS)}")
    from hypliloc.fieldcheck import check_fields  # unknown field (with the nearest) or a value of the wrong type

    check_fields(ModelConfig, overrides, f"model preset {preset!r}")
    base = MODEL_PRESETS[preset]
    modalities = overrides.get("modalities", base.modalities)
    if "bev" in modalities and "bev_shape" not in overrides:
        overrides = {**overrides, "bev_shape": bev_shape_for(modalities, base.bev_shape)}
    return dataclasses.replace(base, **overrides)
