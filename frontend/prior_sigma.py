"""The sigma of the LiDAR prior's translation, from how well the alignment fitted.

A model that takes the prior's translation as it is (translation_correction off) knows each
step's error only through the alignment's quality: the share of points that agreed, their
residual, the information along each axis, the share of the scan on surfaces, and the speed.
Fog and rain take inliers and information away, and the errors grow with it; a sigma from the
network's hidden state, trained on the whole window's loss, did not follow them (too wide in
clear noon, too narrow at night in the rain).

Per axis, log sigma is a quadratic (without cross terms) in the log quality (`sigma_features`;
a linear one left the static drives in fog and rain too wide and the dynamic ones too narrow on
the validation drives), fitted by quantile regression: the 68.27th percentile of log |error|
given the features (a linear program; quantiles commute with the monotone log), so that in any
condition the features tell apart about as many errors fall inside 1 sigma as a Gaussian's
would. The fit needs only the priors and the true motions, not the network.

Three feature sets for the LiDAR (`SIGMA_FEATURE_SETS`, the model's `prior_sigma_features`):
"alignment", the first, from the alignment's quality alone; "extent", which also reads how
much of the scene the scan covers. Fog and a blocked cover both leave fewer surface points, and
a fit that sees only their share cannot tell a fog that empties the scan beyond 10 m (the
forward errors grow tenfold) from a cover over a sector (they do not): "extent" takes the
surface share per azimuth column that has any return, the share of columns with one (a cover
takes whole columns) and the range the surfaces reach (fog takes the far returns first). Its fit
needs drives with both (the dense-fog and blockage training suites). "observability" adds to
those what the alignment's probe found (frontend.lidar_prior, `probe_shift_m`): the share of a
shifted start the solution kept. In fog that leaves only the road within a few metres the
forward motion is not seen at all and the translation is wherever the solve began, the previous
step's: right while the speed holds, off by the whole step where the drive began in such fog
at speed (from zero). "observability_age" adds how old the solve's start is (the stream's
`start_age_steps`: steps since an alignment last saw the forward motion), alone and where the
probe found the start kept: a start carried over many blind steps is as wrong as the speed has
changed since. Its features are held inside the range the fit saw (`feature_range`, stored with
the fit): alignments that match a handful of points have residuals and inlier shares far below
any fitted step, where the quadratic gave a forward sigma of micrometres for metre errors.

The camera's road prior gets the same treatment (`visual_sigma_features`: the share of corners
that agreed and how many, their residual, the share tracked, the speed, a flag for a failed
solve): where the VIO keeps its camera it takes that translation as it is, and the network's own
sigma for it was nearly constant (0.07 m forward by day and at night alike).
"""

from __future__ import annotations

import torch

from a2do_slam import sigma_fit
from a2do_slam.sigma_fit import COVERAGE_1SIGMA
from frontend.lidar_prior import INLIER_SHARE, PRIOR_FEATURES, QUALITY_COLUMN
from frontend.visual_prior import VISUAL_INLIER_SHARE, VISUAL_QUALITY_COLUMN

SIGMA_FEATURE_SETS = {"alignment": 14, "extent": 18, "observability": 20, "observability_age": 24}  # features of each LiDAR set
# The prior columns each set reads at least ([t, quality] up to its last quality column).
SIGMA_FEATURE_COLUMNS = {
    "alignment": PRIOR_FEATURES,
    "extent": QUALITY_COLUMN["reach_m"] + 1,
    "observability": QUALITY_COLUMN["start_retained_x"] + 1,
    "observability_age": QUALITY_COLUMN["start_age_steps"] + 1,
}
RANGE_HELD_SETS = ("observability_age",)  # the sets whose features are held inside the fit's range
PROBE_SETS = ("observability", "observability_age")  # the sets that read the forward probe
SIGMA_FEATURES = SIGMA_FEATURE_SETS["alignment"]
VISUAL_SIGMA_FEATURES = 11
MIN_STEPS_PER_PARAMETER = sigma_fit.MIN_STEPS_PER_PARAMETER  # steps with a prior a fit needs, per parameter of an axis


def sigma_features(prior: torch.Tensor, feature_set: str = "alignment", feature_range: torch.Tensor | None = None) -> torch.Tensor:
    """(..., SIGMA_FEATURE_SETS[feature_set]) from priors (..., PRIOR_WIDTH) [t, quality]
    ("alignment" reads only the first six quality columns, so a 9-long prior will do): log
    residual, log inlier share, log information along x, y, z (already logarithmic), log valid
    share ("extent" and after: per column seen), log speed (m/step), for "extent" and after log
    seen share and log reach (m), for "observability" and after the share of the probe's shift
    kept (clamped to 0-1.5), for "observability_age" log(1 + start age) and that times the kept
    share (clamped to 0-1); then their squares. feature_range (2, F / 2): the lowest and highest
    value of each of those (before squaring) to hold them inside (sigma_feature_range)."""
    if feature_set not in SIGMA_FEATURE_SETS:
        raise ValueError(f"unknown LiDAR sigma feature set {feature_set!r}; known: {', '.join(SIGMA_FEATURE_SETS)}")
    log_floor = lambda x, floor: torch.log(x.clamp(min=floor))  # noqa: E731
    valid_share = prior[..., QUALITY_COLUMN["valid_share"]]
    if prior.shape[-1] < SIGMA_FEATURE_COLUMNS[feature_set]:
        raise ValueError(f"the LiDAR sigma's {feature_set!r} features need {SIGMA_FEATURE_COLUMNS[feature_set]} prior columns, got {prior.shape[-1]}")
    if feature_set != "alignment":
        valid_share = valid_share / prior[..., QUALITY_COLUMN["seen_share"]].clamp(min=1e-3)
    columns = [
        log_floor(prior[..., QUALITY_COLUMN["residual_rms_m"]], 1e-4),
        log_floor(prior[..., QUALITY_COLUMN["inlier_share"]], 1e-3),
        prior[..., QUALITY_COLUMN["log_info_x"]],
        prior[..., QUALITY_COLUMN["log_info_y"]],
        prior[..., QUALITY_COLUMN["log_info_z"]],
        log_floor(valid_share, 1e-3),
        torch.log(prior[..., :3].norm(dim=-1) + 0.05),
    ]
    if feature_set != "alignment":
        columns += [log_floor(prior[..., QUALITY_COLUMN["seen_share"]], 1e-3), log_floor(prior[..., QUALITY_COLUMN["reach_m"]], 1.0)]
    if feature_set in PROBE_SETS:
        columns.append(prior[..., QUALITY_COLUMN["start_retained_x"]].clamp(0.0, 1.5))
    if feature_set == "observability_age":
        log_age = torch.log1p(prior[..., QUALITY_COLUMN["start_age_steps"]].clamp(min=0.0))
        columns += [log_age, log_age * prior[..., QUALITY_COLUMN["start_retained_x"]].clamp(0.0, 1.0)]
    x = torch.stack(columns, dim=-1)  # (..., 7, 9, 10 or 12)
    if feature_range is not None:
        x = torch.maximum(torch.minimum(x, feature_range[1].to(x)), feature_range[0].to(x))
    return torch.cat([x, x * x], dim=-1)


def sigma_feature_range(priors: torch.Tensor, feature_set: str) -> torch.Tensor:
    """(2, SIGMA_FEATURE_SETS[feature_set] / 2): the lowest and highest of each feature (before
    squaring) over the priors (N, PRIOR_WIDTH) a fit uses (those whose alignment matched points)."""
    x = sigma_features(priors[lidar_steps_used(priors)].double(), feature_set)[:, : SIGMA_FEATURE_SETS[feature_set] // 2]
    return torch.stack([x.min(0).values, x.max(0).values]).float()


def visual_sigma_features(prior: torch.Tensor) -> torch.Tensor:
    """(..., VISUAL_SIGMA_FEATURES) from camera priors (..., 7) [t, quality]: log inlier share,
    log inliers (already logarithmic), log residual (px), log tracked share, log speed (m/step),
    their squares, and 1 where the solve failed (no inliers: the translation is zero)."""
    log_floor = lambda x, floor: torch.log(x.clamp(min=floor))  # noqa: E731
    x = torch.stack([
        log_floor(prior[..., VISUAL_INLIER_SHARE], 1e-3),
        prior[..., VISUAL_QUALITY_COLUMN["log_inliers"]],
        log_floor(prior[..., VISUAL_QUALITY_COLUMN["residual_px"]], 1e-2),
        log_floor(prior[..., VISUAL_QUALITY_COLUMN["tracked_share"]], 1e-3),
        torch.log(prior[..., :3].norm(dim=-1) + 0.05),
    ], dim=-1)  # (..., 5)
    failed = (prior[..., VISUAL_INLIER_SHARE] <= 0).to(prior.dtype)[..., None]
    return torch.cat([x, x * x, failed], dim=-1)


def fit_prior_sigma(
    priors: torch.Tensor, true_t: torch.Tensor, quantile: float = COVERAGE_1SIGMA, feature_set: str = "alignment",
) -> tuple[torch.Tensor, torch.Tensor]:
    """weight (3, SIGMA_FEATURE_SETS[feature_set]) and bias (3,) of the LiDAR prior's log sigma
    per axis, from priors (N, PRIOR_WIDTH) and the true translations (N, 3) of the same steps (rows
    whose alignment matched no point are left out: the model does not use the prior there)."""
    used = lidar_steps_used(priors)
    features = sigma_features(priors[used].double(), feature_set)
    return fit_log_sigma(features, priors[used, :3].double() - true_t[used].double(), quantile, "LiDAR")


def fit_visual_prior_sigma(priors: torch.Tensor, true_t: torch.Tensor, quantile: float = COVERAGE_1SIGMA) -> tuple[torch.Tensor, torch.Tensor]:
    """weight (3, VISUAL_SIGMA_FEATURES) and bias (3,) of the camera prior's log sigma per axis,
    from priors (N, 7) and the true translations (N, 3). Failed solves stay in: where the filter
    keeps the camera the model takes the prior's (zero) translation all the same, and their sigma
    has to say so. Rows with no image pair (nothing tracked, the first frame) are left out."""
    used = visual_steps_used(priors)
    return fit_log_sigma(visual_sigma_features(priors[used].double()), priors[used, :3].double() - true_t[used].double(), quantile, "camera")


def lidar_steps_used(priors: torch.Tensor) -> torch.Tensor:
    """(N,) bool: the LiDAR priors (N, PRIOR_WIDTH) whose alignment matched points (the model takes no other)."""
    return priors[:, INLIER_SHARE] > 0


def visual_steps_used(priors: torch.Tensor) -> torch.Tensor:
    """(N,) bool: the camera priors (N, 7) of steps with an image pair (something tracked or solved)."""
    return (priors[:, VISUAL_QUALITY_COLUMN["tracked_share"]] > 0) | (priors[:, VISUAL_INLIER_SHARE] > 0)


def fit_log_sigma(features: torch.Tensor, errors: torch.Tensor, quantile: float = COVERAGE_1SIGMA, what: str = "the") -> tuple[torch.Tensor, torch.Tensor]:
    """weight (3, F) and bias (3,) of log sigma per axis from features (N, F) and errors (N, 3)
    (a2do_slam.sigma_fit: the exact quantile regression, a linear program per axis)."""
    weight, bias = sigma_fit.fit_log_sigma(
        features.double().numpy(), errors.double().abs().numpy(), quantile, f"a {what} prior", MIN_STEPS_PER_PARAMETER,
    )
    return torch.from_numpy(weight).float(), torch.from_numpy(bias).float()
