"""The A2DO network (Lai et al., arXiv 2502.20767), written here in plain torch.

Per time step the inputs are two consecutive frames stacked on channels (previous, current):
vertex and normal images (6 channels each), RGB (6 channels) and the IMU samples between them.

    vertex, normal --ResNet18 (shared)--+                      +-- pooled --> f_L
                      SelectFusion mask | per scale: Transformer over pooled L and V tokens,
    rgb -----------ResNet34-------------+ upsampled and added back (residual)  -- pooled --> f_V
    imu ----------- LSTM ------------------------------------------------------------------> f_I
    temporal filter: MHA(query f_m(t), key/value tokens of h(t-1)) -> keep/drop per modality
    spatial filter: self-attention over F_t -> per-channel keep mask
    decoder: LSTM -> 6-DoF relative pose (rotation vector, translation) + log-variance per DoF
    (with the priors: corrections to the gyro's rotation and to the LiDAR alignment's translation;
    the camera's ground-plane translation where the camera is kept; in an LVIO with both, the two
    weighed by their sigmas)

Hard decisions come from Gumbel-softmax (straight-through) in training and argmax at inference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from frontend.lidar_prior import INLIER_SHARE, PRIOR_FEATURES, PRIOR_WIDTH, LidarPriorConfig, prior_features
from frontend.prior_sigma import PROBE_SETS, SIGMA_FEATURE_COLUMNS, SIGMA_FEATURE_SETS, VISUAL_SIGMA_FEATURES, sigma_features, visual_sigma_features
from frontend.visual_prior import VISUAL_INLIER_SHARE, VISUAL_PRIOR_FEATURES, VisualPriorConfig, visual_prior_features

MODALITIES = ("lidar", "visual", "imu")


@dataclass
class A2doConfig:
    """Model config, saved in every checkpoint so the checkpoint can rebuild its model."""

    size: str = "compact"  # "paper" or "compact"
    variant: str = "lvio"  # "lvio", "vio", "lio"
    ablation: str = "full"  # "base", "tf" (temporal filter), "sf" (spatial filter), "full"
    lidar_hw: tuple[int, int] = (32, 256)
    rgb_hw: tuple[int, int] = (64, 208)
    widths: tuple[int, int, int, int] = (16, 32, 64, 96)
    lidar_blocks: tuple[int, int, int, int] = (1, 1, 1, 1)
    rgb_blocks: tuple[int, int, int, int] = (1, 1, 1, 1)
    imu_samples: int = 10
    imu_hidden: int = 64
    feature_dim: int = 64
    token_grid: tuple[int, int] = (2, 8)
    # The last LiDAR and visual features are average-pooled to this grid and flattened into the
    # modality's feature: (1, 1) is a global mean, which keeps no direction (a 360-degree range
    # image's front and back cells are averaged together); (1, 8) keeps eight azimuth sectors.
    head_grid: tuple[int, int] = (1, 1)
    transformer_heads: int = 4
    transformer_layers: int = 1
    filter_heads: int = 4
    hidden_tokens: int = 4
    decoder_hidden: int = 128
    decoder_layers: int = 2
    gumbel_tau: float = 1.0
    dropout: float = 0.0
    # Predict the rotation as a correction to the gyro's (frontend.imu_prior); without the
    # correction the rotation is the gyro's alone and the network gives translation and sigmas.
    rotation_prior: bool = True
    rotation_correction: bool = True
    # Predict the translation as a correction to the LiDAR's (frontend.lidar_prior) while the LiDAR
    # is kept, by the translation head alone when it is dropped; the prior and its quality also
    # enter the LiDAR feature, so dropping the LiDAR drops them too. LiDAR variants only.
    translation_prior: bool = False
    translation_correction: bool = True  # off: the prior's translation as it is where the LiDAR is kept
    # Where the prior is taken as it is, its sigma from the alignment's quality (frontend.prior_sigma,
    # fitted by `a2do-slam calibrate --fit-prior-sigma`) instead of the network's.
    prior_sigma: bool = False
    # What that sigma is read from (frontend.prior_sigma.SIGMA_FEATURE_SETS): "alignment", the
    # alignment's quality; "extent", also how much of the scene the scan covers (tells dense fog
    # from a blocked cover).
    prior_sigma_features: str = "alignment"
    # The lowest and highest value of each of those features (before squaring) on the steps the
    # sigma was fitted on, to hold them inside ((low, ...), (high, ...); frontend.prior_sigma
    # .RANGE_HELD_SETS store it with the fit); empty: not held.
    prior_sigma_feature_range: tuple = ()
    # Take the camera's translation from the road it sees (frontend.visual_prior) where the
    # temporal filter keeps the camera (and no LiDAR prior is taken); the prior and its quality
    # enter the camera's feature, so the filter can learn when the road is too faint to trust.
    visual_prior: bool = False
    # Where the camera's translation is taken, its sigma from the road alignment's quality
    # (frontend.prior_sigma.visual_sigma_features, fitted by `a2do-slam calibrate --fit-prior-sigma`).
    visual_prior_sigma: bool = False
    # Streaming inference only (frontend.odometry): where the temporal filter drops the camera, its
    # translation is taken all the same if its calibrated sigma (above) is below that of the
    # network's own translation (which training fits on just such steps). Not the other way round:
    # where the camera is kept, training never fitted the network's own translation or its sigma.
    visual_prior_rescue: bool = False
    # Streaming inference only: where the filter keeps the camera, the same step is also decoded
    # with the camera dropped, and that step is taken instead if its translation's calibrated
    # sigma is below the camera prior's. Training fits the dropped step's sigma only where the
    # filter drops the camera (at night in the rain); by day the shipped VIO's dropped step says
    # a near-constant speed, so the veto helps in dense fog and hurts in heavy rain (README).
    visual_prior_veto: bool = False
    # Streaming inference only: on a step whose road solve failed (no inliers, no translation)
    # the camera counts as missing, as in a frame without an image, so that a filter that keeps
    # it cannot take the failed solve's zero translation (the shipped VIO has it on; training,
    # validation and calibration count it so with training.drop_failed_visual_prior).
    drop_failed_visual_prior: bool = False
    # Streaming inference only: on a step whose LiDAR alignment failed (no inliers: a scan rain or
    # a cover has emptied of surfaces) the LiDAR counts as missing, as in a frame without a scan,
    # so that the network does not read the broken scan's features (it was never trained on one;
    # docs/frontend.md, "The LiDAR where rain breaks it").
    drop_failed_lidar_prior: bool = False
    # The camera prior's floor on corner strength (frontend.visual_prior.VisualPriorConfig), for
    # training and inference alike; checkpoints saved before it existed computed their priors
    # without one (0.0), which is what they load with.
    visual_prior_min_corner_eigenvalue: float = 3e-4
    # Which neighbours a previous scan's point needs to count in the LiDAR prior
    # (frontend.lidar_prior.LidarPriorConfig.neighbours), for training and inference alike: "all"
    # (the 3x3 block on surfaces, what checkpoints saved before the choice existed computed their
    # priors with) or "one" (one horizontal and one vertical surface neighbour).
    lidar_prior_neighbours: str = "all"
    # ... and the nearest return it takes (LidarPriorConfig.min_range_m; 0.0, every return, is
    # what checkpoints saved before the setting existed computed their priors with).
    lidar_prior_min_range_m: float = 0.0
    # ... and how many returns that cut leaves at least (LidarPriorConfig.min_range_keep; 0, a
    # fixed cut, is what checkpoints saved before the setting existed computed their priors with).
    lidar_prior_min_range_keep: int = 0
    # ... and the start shift of its probe of the forward motion's observability
    # (LidarPriorConfig.probe_shift_m; 0.0, no probe, is what checkpoints saved before the setting
    # existed load with). The "observability" sigma features read its result.
    lidar_prior_probe_shift_m: float = 0.0
    # ... and where a step with gyro samples takes the rotation it solves the translation with,
    # and gives as its own (LidarPriorConfig.rotation): "gyro" (what checkpoints saved before the
    # setting existed load with), "scans" (solved from the scans, started from the gyro's, the
    # sweep deskewed first) or "scans_yaw" (the gyro's, turned by that solve's yaw).
    lidar_prior_rotation: str = "gyro"
    # Streaming inference only: up to this many consecutive steps whose road solve failed (with
    # drop_failed_visual_prior) after a step whose camera the filter kept take that step's
    # translation again (a constant-velocity bridge over a lost step, as visual odometry does),
    # instead of the network's own; its variance grows at the n-th bridged step by
    # (n * bridge_accel_m_s2 * dt^2)^2 per axis, the speed change an acceleration that size could
    # bring. 0: off.
    bridge_failed_visual_prior_steps: int = 0
    bridge_accel_m_s2: float = 2.0
    # An LVIO with both priors: where the LiDAR's translation is taken and the filter keeps a
    # camera whose road solve succeeded, the translation is the two priors' inverse-variance mean
    # per axis (their sigmas from the alignments' quality, prior_sigma and visual_prior_sigma),
    # its variance theirs combined, instead of the LiDAR's alone. Where the two disagree by more
    # than fuse_priors_gate (their squared difference over the summed variances, summed over the
    # axes: chi-square with 3 degrees of freedom, 11.34 at 99 %), the one with the smaller
    # variance is taken alone.
    fuse_priors: bool = False
    fuse_priors_gate: float = 11.34

    def __post_init__(self):
        if self.prior_sigma and self.translation_correction:
            raise ValueError("prior_sigma describes the LiDAR prior's own errors: it needs translation_correction=false")
        if self.visual_prior_sigma and not self.visual_prior:
            raise ValueError("visual_prior_sigma describes the camera prior's errors: it needs visual_prior=true")
        if self.visual_prior_rescue and not self.visual_prior_sigma:
            raise ValueError("visual_prior_rescue compares the camera prior's sigma with the network's: it needs visual_prior_sigma=true")
        if self.drop_failed_visual_prior and not self.visual_prior:
            raise ValueError("drop_failed_visual_prior drops the camera where its road prior failed: it needs visual_prior=true")
        if self.drop_failed_lidar_prior and not self.uses_translation_prior:
            raise ValueError("drop_failed_lidar_prior drops the LiDAR where its alignment failed: it needs a model with the LiDAR and translation_prior=true")
        if self.lidar_prior_rotation != "gyro" and not self.uses_translation_prior:
            raise ValueError(f"lidar_prior_rotation={self.lidar_prior_rotation!r} takes the rotation from the LiDAR prior's solve: it needs a model with the LiDAR and translation_prior=true")
        if self.visual_prior_veto and not self.visual_prior_sigma:
            raise ValueError("visual_prior_veto compares the camera prior's sigma with the network's: it needs visual_prior_sigma=true")
        steps = self.bridge_failed_visual_prior_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"bridge_failed_visual_prior_steps must be a whole number of steps >= 0, got {steps!r}")
        if steps and not (self.drop_failed_visual_prior and self.visual_prior_sigma):
            raise ValueError("bridge_failed_visual_prior_steps bridges failed road solves with the camera's calibrated translation: it needs drop_failed_visual_prior=true and visual_prior_sigma=true")
        if self.fuse_priors and not (self.translation_prior and self.prior_sigma and self.visual_prior and self.visual_prior_sigma and self.variant == "lvio"):
            raise ValueError(
                "fuse_priors weighs the LiDAR's and the camera's translations by their sigmas: it needs an lvio with translation_prior, prior_sigma, "
                "visual_prior and visual_prior_sigma all true"
            )
        if self.prior_sigma_features not in SIGMA_FEATURE_SETS:
            raise ValueError(f"prior_sigma_features must be one of {', '.join(SIGMA_FEATURE_SETS)}, got {self.prior_sigma_features!r}")
        if self.prior_sigma and self.prior_sigma_features in PROBE_SETS and not self.lidar_prior_probe_shift_m:
            raise ValueError(f"prior_sigma_features {self.prior_sigma_features!r} reads the LiDAR prior's probe: it needs lidar_prior_probe_shift_m > 0 (e.g. 0.3)")
        if self.prior_sigma_feature_range:
            width = SIGMA_FEATURE_SETS[self.prior_sigma_features] // 2
            if len(self.prior_sigma_feature_range) != 2 or any(len(side) != width for side in self.prior_sigma_feature_range):
                raise ValueError(f"prior_sigma_feature_range is (low, high) with {width} values each for the {self.prior_sigma_features!r} features")
        gate = self.fuse_priors_gate
        if isinstance(gate, bool) or not isinstance(gate, (int, float)) or not gate > 0.0:
            raise ValueError(f"fuse_priors_gate must be a number > 0 (chi-square, 3 degrees of freedom), got {gate!r}")
        floor = self.visual_prior_min_corner_eigenvalue
        if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not floor >= 0.0:
            raise ValueError(f"visual_prior_min_corner_eigenvalue must be a number >= 0 (e.g. 0.0003), got {floor!r}")
        try:
            self.lidar_prior_config  # LidarPriorConfig checks its settings; its message names the model's key
        except ValueError as err:
            raise ValueError(str(err).replace("LidarPriorConfig.", "lidar_prior_")) from None

    @classmethod
    def paper(cls, **overrides) -> "A2doConfig":
        """ResNet18 / ResNet34 widths and depths and full-size inputs."""
        base = dict(
            size="paper", lidar_hw=(64, 1024), rgb_hw=(192, 640), widths=(64, 128, 256, 512),
            lidar_blocks=(2, 2, 2, 2), rgb_blocks=(3, 4, 6, 3), imu_hidden=128, feature_dim=256,
            token_grid=(2, 8), transformer_heads=4, decoder_hidden=512,
        )
        base.update(overrides)
        return cls(**base)

    @classmethod
    def compact(cls, **overrides) -> "A2doConfig":
        return cls(**overrides)

    @property
    def uses(self) -> dict[str, bool]:
        return {"lidar": self.variant in ("lvio", "lio"), "visual": self.variant in ("lvio", "vio"), "imu": True}

    @property
    def uses_translation_prior(self) -> bool:
        return self.translation_prior and self.uses["lidar"]

    @property
    def uses_visual_prior(self) -> bool:
        return self.visual_prior and self.uses["visual"]

    @property
    def lidar_prior_config(self) -> LidarPriorConfig:
        return LidarPriorConfig(
            neighbours=self.lidar_prior_neighbours, min_range_m=self.lidar_prior_min_range_m, min_range_keep=self.lidar_prior_min_range_keep,
            probe_shift_m=self.lidar_prior_probe_shift_m, rotation=self.lidar_prior_rotation,
        )

    @property
    def visual_prior_config(self) -> VisualPriorConfig:
        return VisualPriorConfig(min_corner_eigenvalue=self.visual_prior_min_corner_eigenvalue)

    @property
    def temporal_filter(self) -> bool:
        return self.ablation in ("tf", "full")

    @property
    def spatial_filter(self) -> bool:
        return self.ablation in ("sf", "full")

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "A2doConfig":
        d = dict(d)
        d.setdefault("rotation_prior", False)  # checkpoints saved before the prior existed
        d.setdefault("visual_prior_min_corner_eigenvalue", 0.0)  # and before the corner floor
        for k in ("lidar_hw", "rgb_hw", "widths", "lidar_blocks", "rgb_blocks", "token_grid", "head_grid"):
            if k in d:
                d[k] = tuple(d[k])
        if "prior_sigma_feature_range" in d:
            d["prior_sigma_feature_range"] = tuple(tuple(float(x) for x in side) for side in d["prior_sigma_feature_range"])
        return cls(**d)


# --- ResNet encoders -----------------------------------------------------------------------


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class ResNetEncoder(nn.Module):
    """A ResNet feature extractor (stem + 4 stages of basic blocks), run stage by stage.
    With widths (64, 128, 256, 512) and blocks (2, 2, 2, 2) it is ResNet18's, with (3, 4, 6, 3)
    ResNet34's (the stem takes `in_channels` instead of 3)."""

    def __init__(self, in_channels: int, widths, blocks):
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False), nn.BatchNorm2d(widths[0]), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1)
        )
        stages = []
        cin = widths[0]
        for i, (w, n) in enumerate(zip(widths, blocks)):
            layers = [BasicBlock(cin, w, 1 if i == 0 else 2)] + [BasicBlock(w, w, 1) for _ in range(n - 1)]
            stages.append(nn.Sequential(*layers))
            cin = w
        self.stages = nn.ModuleList(stages)


class SelectFusion(nn.Module):
    """MLP channel attention: a soft mask over the concatenated vertex and normal features."""

    def __init__(self, channels: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(2 * channels, channels // 2 + 1), nn.ReLU(inplace=True), nn.Linear(channels // 2 + 1, 2 * channels))

    def forward(self, f_vertex: torch.Tensor, f_normal: torch.Tensor) -> torch.Tensor:
        C = f_vertex.shape[1]
        pooled = torch.cat([f_vertex.mean(dim=(2, 3)), f_normal.mean(dim=(2, 3))], dim=1)  # (B, 2C)
        mask = torch.sigmoid(self.mlp(pooled))[:, :, None, None]  # (B, 2C, 1, 1)
        return f_vertex * mask[:, :C] + f_normal * mask[:, C:]


class TokenFusion(nn.Module):
    """TransFuser-style fusion at one scale: both feature maps are average-pooled to a token grid,
    given positional and modality-type embeddings, mixed by a Transformer, then upsampled
    bilinearly and added back to each map."""

    def __init__(self, channels: int, grid: tuple[int, int], heads: int, layers: int, dropout: float):
        super().__init__()
        self.grid = grid
        n = grid[0] * grid[1]
        self.pos = nn.Parameter(torch.zeros(1, 2 * n, channels))
        self.modality_type = nn.Parameter(torch.zeros(2, channels))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.modality_type, std=0.02)
        heads = max(1, min(heads, channels // 8))
        while channels % heads:
            heads -= 1
        layer = nn.TransformerEncoderLayer(channels, heads, 2 * channels, dropout, batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def forward(self, f_a: torch.Tensor, f_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, C = f_a.shape[:2]
        n = self.grid[0] * self.grid[1]
        ta = F.adaptive_avg_pool2d(f_a, self.grid).flatten(2).transpose(1, 2) + self.modality_type[0]  # (B, n, C)
        tb = F.adaptive_avg_pool2d(f_b, self.grid).flatten(2).transpose(1, 2) + self.modality_type[1]  # (B, n, C)
        out = self.transformer(torch.cat([ta, tb], dim=1) + self.pos)  # (B, 2n, C)
        oa = out[:, :n].transpose(1, 2).reshape(B, C, *self.grid)
        ob = out[:, n:].transpose(1, 2).reshape(B, C, *self.grid)
        return (
            f_a + F.interpolate(oa, size=f_a.shape[2:], mode="bilinear", align_corners=False),
            f_b + F.interpolate(ob, size=f_b.shape[2:], mode="bilinear", align_corners=False),
        )


class ImuEncoder(nn.Module):
    def __init__(self, hidden: int):
        super().__init__()
        self.lstm = nn.LSTM(12, hidden, num_layers=2, batch_first=True)

    def forward(self, imu: torch.Tensor) -> torch.Tensor:
        """imu: (B, 2, samples, 6) previous and current interval -> (B, hidden)."""
        B, _, S, _ = imu.shape
        x = imu.permute(0, 2, 1, 3).reshape(B, S, 12)  # both intervals side by side per instant
        out, _ = self.lstm(x)
        return out[:, -1]


def gumbel_decision(logits: torch.Tensor, tau: float, training: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(hard decision in {0, 1} for 'keep', keep probability) from (..., 2) logits [drop, keep].

    Training: straight-through Gumbel-softmax (hard forward, soft gradient). Eval: argmax.
    """
    prob_keep = torch.softmax(logits, dim=-1)[..., 1]
    if training:
        hard = F.gumbel_softmax(logits, tau=tau, hard=True)[..., 1]
    else:
        hard = (logits[..., 1] > logits[..., 0]).to(logits.dtype)
    return hard, prob_keep


class TemporalFilter(nn.Module):
    """Keep or drop each modality: multi-head attention of the modality features at t (queries)
    over the decoder's previous hidden state split into tokens (keys and values)."""

    def __init__(self, dim: int, decoder_hidden: int, tokens: int, heads: int):
        super().__init__()
        self.tokens = tokens
        self.h_proj = nn.Linear(decoder_hidden, tokens * dim)
        heads = max(1, min(heads, dim // 8))
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.head = nn.Sequential(nn.Linear(2 * dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 2))
        nn.init.constant_(self.head[-1].bias, 0.0)
        with torch.no_grad():
            self.head[-1].bias[1] = 2.0  # start by keeping everything

    def forward(self, feats: torch.Tensor, h_prev: torch.Tensor) -> torch.Tensor:
        """feats: (B, M, dim), h_prev: (B, decoder_hidden) -> logits (B, M, 2)."""
        B, M, D = feats.shape
        kv = self.h_proj(h_prev).reshape(B, self.tokens, D)  # (B, tokens, dim)
        ctx, _ = self.attn(feats, kv, kv)  # (B, M, dim)
        return self.head(torch.cat([feats, ctx], dim=-1))


class SpatialFilter(nn.Module):
    """Per-channel keep mask over F_t from self-attention across the modality tokens."""

    def __init__(self, dim: int, modalities: int, heads: int):
        super().__init__()
        heads = max(1, min(heads, dim // 8))
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.logits = nn.Linear(dim, 2 * dim)
        nn.init.zeros_(self.logits.weight)
        with torch.no_grad():
            self.logits.bias.zero_()
            self.logits.bias[1::2] = 2.0

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens: (B, M, dim) -> channel logits (B, M, dim, 2)."""
        B, M, D = tokens.shape
        ctx, _ = self.attn(tokens, tokens, tokens)
        return self.logits(ctx + tokens).reshape(B, M, D, 2)


def _drop_stored_use_mask(module, state_dict, prefix, *args) -> None:
    """Load hook: ignore the use_mask that checkpoints before it was derived from the config stored."""
    state_dict.pop(prefix + "use_mask", None)


class A2do(nn.Module):
    def __init__(self, config: A2doConfig):
        super().__init__()
        self.config = c = config
        w = c.widths
        self.lidar_encoder = ResNetEncoder(6, w, c.lidar_blocks)
        self.rgb_encoder = ResNetEncoder(6, w, c.rgb_blocks)
        self.select_fusion = nn.ModuleList([SelectFusion(ch) for ch in w])
        self.token_fusion = nn.ModuleList([TokenFusion(ch, c.token_grid, c.transformer_heads, c.transformer_layers, c.dropout) for ch in w])
        self.imu_encoder = ImuEncoder(c.imu_hidden)
        D = c.feature_dim
        cells = c.head_grid[0] * c.head_grid[1]
        self.proj = nn.ModuleDict({"lidar": nn.Linear(w[-1] * cells, D), "visual": nn.Linear(w[-1] * cells, D), "imu": nn.Linear(c.imu_hidden, D)})
        if c.uses_translation_prior:
            # Both start at zero: a model fine-tuned from one without the prior starts from the
            # prior's translation where the LiDAR is kept and from its own where it is not.
            self.prior_proj = nn.Linear(PRIOR_FEATURES, D)
            self.prior_correction_head = nn.Linear(c.decoder_hidden, 3)
            for layer in (self.prior_proj, self.prior_correction_head):
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)
            if c.prior_sigma:
                self.prior_sigma_head = nn.Linear(SIGMA_FEATURE_SETS[c.prior_sigma_features], 3)  # log sigma per axis
                held = torch.tensor(c.prior_sigma_feature_range) if c.prior_sigma_feature_range else torch.zeros(0)
                self.register_buffer("prior_sigma_feature_range", held, persistent=False)  # (2, features / 2) or empty
        if c.uses_visual_prior:
            self.visual_prior_proj = nn.Linear(VISUAL_PRIOR_FEATURES, D)  # starts at zero, as prior_proj
            nn.init.zeros_(self.visual_prior_proj.weight)
            nn.init.zeros_(self.visual_prior_proj.bias)
            if c.visual_prior_sigma:
                self.visual_prior_sigma_head = nn.Linear(VISUAL_SIGMA_FEATURES, 3)  # log sigma per axis
        self.temporal = TemporalFilter(D, c.decoder_hidden, c.hidden_tokens, c.filter_heads)
        self.spatial = SpatialFilter(D, len(MODALITIES), c.filter_heads)
        self.decoder = nn.LSTM(len(MODALITIES) * D, c.decoder_hidden, num_layers=c.decoder_layers, batch_first=True)
        self.pose_head = nn.Linear(c.decoder_hidden, 6)
        self.logvar_head = nn.Linear(c.decoder_hidden, 6)
        nn.init.zeros_(self.pose_head.weight)
        nn.init.zeros_(self.pose_head.bias)
        nn.init.zeros_(self.logvar_head.weight)
        nn.init.constant_(self.logvar_head.bias, -4.0)
        # Which modalities the variant uses follows its config, never a checkpoint: a VIO fine-tuned
        # from an LVIO must not inherit the LVIO's mask (older checkpoints stored it).
        self.register_buffer("use_mask", torch.tensor([float(c.uses[m]) for m in MODALITIES]), persistent=False)
        self.register_load_state_dict_pre_hook(_drop_stored_use_mask)
        # In training, also report each decision's translation gap (_translation_gaps): set by a
        # training whose loss reads it (training.decision_gradient: midpoint).
        self.reports_translation_gaps = False

    def encode(self, vertex, normal, rgb, imu) -> torch.Tensor:
        """One step's features (B, M, D): vertex/normal (B, 6, H, W), rgb (B, 6, h, w), imu (B, 2, S, 6)."""
        le, re = self.lidar_encoder, self.rgb_encoder
        # A variant's unused sensor is blanked at the input, so that the cross-modal token fusion
        # cannot carry its information into the other modality's features.
        if not self.config.uses["lidar"]:
            vertex, normal = torch.zeros_like(vertex), torch.zeros_like(normal)
        if not self.config.uses["visual"]:
            rgb = torch.zeros_like(rgb)
        fv, fn, fr = le.stem(vertex), le.stem(normal), re.stem(rgb)
        fl = None
        for k in range(4):
            fv, fn, fr = le.stages[k](fv), le.stages[k](fn), re.stages[k](fr)
            fl = self.select_fusion[k](fv, fn)
            fl_new, fr = self.token_fusion[k](fl, fr)
            delta = fl_new - fl
            fv, fn, fl = fv + delta, fn + delta, fl_new
        pool = lambda f: F.adaptive_avg_pool2d(f, self.config.head_grid).flatten(1)  # noqa: E731  (B, C, h, w) -> (B, C * cells)
        feats = torch.stack(
            [self.proj["lidar"](pool(fl)), self.proj["visual"](pool(fr)), self.proj["imu"](self.imu_encoder(imu))],
            dim=1,
        )  # (B, M, D)
        return feats

    def _take_priors(self, pose, logvar, keep, h, lidar_prior, visual_prior) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """The step's translation and its log variance where the decisions `keep` (B, M) take a
        prior's in place of the head's own (pose, logvar (B, 6) as the heads gave them); also
        prior_taken (B,) and the extra outputs."""
        c = self.config
        prior_taken = pose.new_zeros(pose.shape[0])  # 1 where the translation is a prior's, not the head's own
        extra = {}  # the camera prior's log variance (B, 3), where it has one: streaming inference's rescue reads it
        if c.uses_visual_prior:
            # Where the filter keeps the camera, the road's translation as it is, whatever its
            # quality: telling a failed prior from a good one is the filter's to learn.
            taken = keep[:, 1:2]
            pose = torch.cat([pose[:, :3], taken * visual_prior[:, :3] + (1.0 - taken) * pose[:, 3:]], dim=1)
            if c.visual_prior_sigma:  # the prior's sigma where it is taken
                visual_logvar = (2.0 * self.visual_prior_sigma_head(visual_sigma_features(visual_prior))).clamp(-24.0, 6.0)
                logvar = torch.cat([logvar[:, :3], taken * visual_logvar + (1.0 - taken) * logvar[:, 3:]], dim=1)
                extra["visual_prior_logvar"] = visual_logvar
            prior_taken = torch.maximum(prior_taken, taken[:, 0])
        if c.uses_translation_prior:
            # Where the LiDAR is kept (and was there in both frames) and the alignment found
            # matching points: the prior plus a correction; elsewhere the translation head's own.
            kept = keep[:, :1] * (lidar_prior[:, INLIER_SHARE : INLIER_SHARE + 1] > 0).to(keep.dtype)
            corrected = lidar_prior[:, :3] + self.prior_correction_head(h) if c.translation_correction else lidar_prior[:, :3]
            pose = torch.cat([pose[:, :3], kept * corrected + (1.0 - kept) * pose[:, 3:]], dim=1)
            prior_taken = torch.maximum(prior_taken, kept[:, 0])
            if c.prior_sigma:  # the prior's sigma where it is taken
                # (B, 3); the alignment's sigma along z on a flat road can be a tenth of a millimetre
                held = self.prior_sigma_feature_range if self.prior_sigma_feature_range.numel() else None
                prior_logvar = (2.0 * self.prior_sigma_head(sigma_features(lidar_prior, c.prior_sigma_features, held))).clamp(-24.0, 6.0)
                logvar = torch.cat([logvar[:, :3], kept * prior_logvar + (1.0 - kept) * logvar[:, 3:]], dim=1)
            if c.fuse_priors:
                # Both priors where both are there: each axis weighted by the other's variance,
                # unless they disagree beyond the gate; then the surer one alone.
                both = kept * taken * (visual_prior[:, VISUAL_INLIER_SHARE : VISUAL_INLIER_SHARE + 1] > 0).to(keep.dtype)  # (B, 1)
                var_lidar, var_camera = prior_logvar.exp(), visual_logvar.exp()  # (B, 3) each
                consistent = ((corrected - visual_prior[:, :3]) ** 2 / (var_lidar + var_camera)).sum(dim=1, keepdim=True) <= c.fuse_priors_gate  # (B, 1)
                lidar_surer = (var_lidar.sum(dim=1, keepdim=True) <= var_camera.sum(dim=1, keepdim=True)).to(keep.dtype)  # (B, 1)
                lidar_weight = torch.where(consistent, torch.sigmoid(visual_logvar - prior_logvar), lidar_surer.expand(-1, 3))  # (B, 3) var_cam / (var_lidar + var_cam)
                fused = lidar_weight * corrected + (1.0 - lidar_weight) * visual_prior[:, :3]
                combined_logvar = prior_logvar + visual_logvar - torch.logaddexp(prior_logvar, visual_logvar)
                fused_logvar = torch.where(consistent, combined_logvar, lidar_surer * prior_logvar + (1.0 - lidar_surer) * visual_logvar)
                pose = torch.cat([pose[:, :3], both * fused + (1.0 - both) * pose[:, 3:]], dim=1)
                logvar = torch.cat([logvar[:, :3], both * fused_logvar + (1.0 - both) * logvar[:, 3:]], dim=1)
                extra["lidar_weight"] = both * lidar_weight + (1.0 - both) * kept  # 1 where the LiDAR's alone, 0 where not taken
        return pose, logvar, prior_taken, extra

    def _translation_gaps(self, pose, logvar, keep, available, h, lidar_prior, visual_prior, translation) -> torch.Tensor:
        """(B, M) squared distance between the step's translation (B, 3) and the one it would have
        with one modality's decision turned round, the rest as decided: what choosing between a
        prior's translation and another costs or gains (zero for a modality no prior depends on).
        The loss's midpoint decision gradient reads it (LossWeights.decision_midpoint)."""
        gaps = torch.zeros_like(keep)
        with torch.no_grad():
            for m in range(len(MODALITIES) - 1):  # the IMU's decision chooses no translation
                turned = keep.detach().clone()
                turned[:, m] = available[:, m] - turned[:, m]  # a missing modality stays dropped
                other = self._take_priors(pose.detach(), logvar.detach(), turned, h.detach(), lidar_prior, visual_prior)[0][:, 3:]
                gaps[:, m] = ((other - translation.detach()) ** 2).sum(-1)
        return gaps

    def step(
        self, feats: torch.Tensor, present: torch.Tensor, state=None, forced_keep: torch.Tensor | None = None, rot_prior: torch.Tensor | None = None,
        lidar_prior: torch.Tensor | None = None, visual_prior: torch.Tensor | None = None, state_only: bool = False,
    ) -> dict:
        """One decoder step from features (B, M, D), with present (B, M) marking modalities the
        frame actually has. state: the decoder LSTM (h, c) or None. forced_keep (B, M): decisions
        imposed from outside (the warm-up's random frame rejection) instead of the filter's.
        rot_prior (B, 3): the gyro's rotation vector, required when config.rotation_prior.
        lidar_prior (B, PRIOR_WIDTH): the LiDAR's translation and its quality (frontend.lidar_prior;
        the first PRIOR_FEATURES columns will do for a model whose sigma reads only the alignment),
        required when config.uses_translation_prior. visual_prior (B, 7): the camera's translation
        and its quality (frontend.visual_prior), required when config.uses_visual_prior. state_only:
        only {"state": ...}, without the heads and priors (a streaming window's earlier steps)."""
        B, M, D = feats.shape
        c = self.config
        if c.rotation_prior and rot_prior is None:
            raise ValueError("this model predicts a correction to the gyro rotation: rot_prior (B, 3) is required")
        if c.uses_translation_prior:
            if lidar_prior is None:
                raise ValueError(f"this model predicts a correction to the LiDAR translation: lidar_prior (B, {PRIOR_WIDTH}) is required")
            needed = SIGMA_FEATURE_COLUMNS[c.prior_sigma_features] if c.prior_sigma else PRIOR_FEATURES
            if lidar_prior.shape[-1] < needed:
                what = {"extent": "the scan's extent", "observability": "the scan's extent and the forward probe", "observability_age": "the scan's extent, the forward probe and the start's age"}.get(c.prior_sigma_features, "the alignment")
                raise ValueError(f"this model's LiDAR sigma reads {what}: lidar_prior (B, >= {needed}) is required, got {lidar_prior.shape[-1]} columns")
            lidar_token = feats[:, 0] + self.prior_proj(prior_features(lidar_prior))  # (B, D)
            feats = torch.cat([lidar_token[:, None], feats[:, 1:]], dim=1)
        if c.uses_visual_prior:
            if visual_prior is None:
                raise ValueError("this model takes the camera's translation: visual_prior (B, 7) is required")
            visual_token = feats[:, 1] + self.visual_prior_proj(visual_prior_features(visual_prior))  # (B, D)
            feats = torch.cat([feats[:, :1], visual_token[:, None], feats[:, 2:]], dim=1)
        if state is None:
            h0 = feats.new_zeros(c.decoder_layers, B, c.decoder_hidden)
            state = (h0, h0.clone())
        available = present * self.use_mask  # (B, M)
        if c.temporal_filter:
            logits = self.temporal(feats, state[0][-1])
            hard, prob = gumbel_decision(logits, c.gumbel_tau, self.training)
            if forced_keep is not None:
                hard = forced_keep
        else:
            prob = torch.ones(B, M, device=feats.device)
            hard = prob
        keep = hard * available  # missing or unused modalities are dropped
        x = feats * keep[..., None]  # F_t with dropped features zeroed, (B, M, D)
        if c.spatial_filter:
            ch_hard, ch_prob = gumbel_decision(self.spatial(x), c.gumbel_tau, self.training)  # (B, M, D)
            x = x * ch_hard
            keep_ratio = (ch_hard * keep[..., None]).sum(dim=(1, 2)) / (keep.sum(dim=1) * D).clamp(min=1.0)
        else:
            keep_ratio = torch.ones(B, device=feats.device)
        out, state = self.decoder(x.reshape(B, 1, M * D), state)
        if state_only:
            return {"state": state}
        h = out[:, 0]
        pose = self.pose_head(h)  # (B, 6): rotation vector (rad), translation (m)
        logvar = self.logvar_head(h).clamp(-16.0, 6.0)  # (B, 6), same order
        if c.rotation_prior:
            rotation = rot_prior + pose[:, :3] if c.rotation_correction else rot_prior
            pose = torch.cat([rotation, pose[:, 3:]], dim=1)
        own_pose, own_logvar = pose, logvar  # the heads' (B, 6), before any prior replaces the translation
        pose, logvar, prior_taken, extra = self._take_priors(pose, logvar, keep, h, lidar_prior, visual_prior)
        if self.training and self.reports_translation_gaps:
            extra["translation_gap2"] = self._translation_gaps(own_pose, own_logvar, keep, available, h, lidar_prior, visual_prior, pose[:, 3:])
        return {
            "pose": pose,
            "logvar": logvar,
            "keep": keep,
            "keep_prob": prob * available,
            "spatial_keep_ratio": keep_ratio,
            "prior_taken": prior_taken,
            "own_translation": own_pose[:, 3:],
            **extra,
            "state": state,
        }

    def forward(self, vertex, normal, rgb, imu, present, forced_keep=None, rot_prior=None, lidar_prior=None, visual_prior=None) -> dict:
        """A window: vertex/normal (B, T, 6, H, W), rgb (B, T, 6, h, w), imu (B, T, 2, S, 6),
        present (B, T, M), rot_prior (B, T, 3) or None, lidar_prior (B, T, PRIOR_WIDTH) or None,
        visual_prior (B, T, 7) or None. Returns
        poses (B, T, 6), logvars (B, T, 6), keeps (B, T, M), prior_taken (B, T) (1 where the translation is a prior's),
        own_translation (B, T, 3) (the translation head's, also where a prior's replaced it); in
        training, when reports_translation_gaps, also translation_gap2 (B, T, M) (see _translation_gaps)."""
        B, T = vertex.shape[:2]
        flat = lambda x: x.reshape(B * T, *x.shape[2:])  # noqa: E731
        feats = self.encode(flat(vertex), flat(normal), flat(rgb), flat(imu)).reshape(B, T, len(MODALITIES), -1)
        state = None
        outs = []
        for t in range(T):
            o = self.step(
                feats[:, t], present[:, t], state, None if forced_keep is None else forced_keep[:, t], None if rot_prior is None else rot_prior[:, t],
                None if lidar_prior is None else lidar_prior[:, t], None if visual_prior is None else visual_prior[:, t],
            )
            state = o["state"]
            outs.append(o)
        return {
            "pose": torch.stack([o["pose"] for o in outs], 1),
            "logvar": torch.stack([o["logvar"] for o in outs], 1),
            "keep": torch.stack([o["keep"] for o in outs], 1),
            "keep_prob": torch.stack([o["keep_prob"] for o in outs], 1),
            "spatial_keep_ratio": torch.stack([o["spatial_keep_ratio"] for o in outs], 1),
            "prior_taken": torch.stack([o["prior_taken"] for o in outs], 1),
            "own_translation": torch.stack([o["own_translation"] for o in outs], 1),
            **({"translation_gap2": torch.stack([o["translation_gap2"] for o in outs], 1)} if "translation_gap2" in outs[0] else {}),
        }
