"""The LiDAR's translation between two frames, the prior the network corrects.

With the rotation taken from the gyro (frontend.imu_prior), the translation that lines the
current scan up with the previous one is a linear least-squares problem: projective
point-to-plane alignment of the two vertex images. Each current point, rotated and shifted into
the previous frame, is projected into the previous vertex image; the pixel it lands on gives the
point and normal it is compared with (no search), and a few Gauss-Newton steps with a shrinking
outlier gate solve for the translation. Damping pulls the solution towards the start (the
previous step's translation) along directions the scene does not constrain (a straight road
between parallel walls says little about the forward motion). Where a step has no gyro samples
(a dataset without an IMU, or a gap in its stream), the rotation comes from the scans first: the
same association solved in all six degrees of freedom (rotation_from_scans), then the
translation as above with that rotation; with the gyro, a model may take that solve's rotation,
started from the gyro's, or its yaw alone (LidarPriorConfig.rotation).

Besides the translation it returns what the network needs to judge it: the share of points that
agreed, their residual, and how well each direction was constrained; and two facts of the scan
that tell a fog from a blocked cover, which both leave fewer surface points: the share of
azimuth columns with any return (a cover blocks a sector, fog none) and how far the surfaces
reach (fog takes the far returns first, a cover or rain no range in particular). With
`probe_shift_m` it also says whether the scan saw the forward motion at all: the same alignment
started that far ahead, and the share of that shift its solution kept (0 where the scene pins
the motion, near 1 where it does not and the answer is wherever the solve began; the
information along x says little here, a road's noisy normals give it some in any fog).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from a2do_slam import geometry
from a2do_slam.deskew import motion_compensate
from a2do_slam.types import LidarModel, Sequence
from frontend.losses import so3_exp
from frontend.projection import ProjectionConfig, normals_from_vertex, spherical_projection

# Quality features that go with a prior (their order in the `quality` tensor). The network's
# input is the translation and the first six (PRIOR_FEATURES); seen_share and reach_m, added
# later, are read by the sigma fit only (frontend.prior_sigma), so earlier models are unchanged.
# start_retained_x, later still, is 0 unless the probe is on; a prior cached without it lacks the column.
# start_age_steps, last, is the stream's rather than the solve's (start_ages): how many steps back
# the alignment the solve started from saw the forward motion; caches leave it out.
QUALITY_NAMES = ("inlier_share", "residual_rms_m", "log_info_x", "log_info_y", "log_info_z", "valid_share", "seen_share", "reach_m", "start_retained_x", "start_age_steps")
SOLVE_QUALITY = len(QUALITY_NAMES) - 1  # the quality columns translation_prior gives
PRIOR_FEATURES = 9
PRIOR_WIDTH = 3 + len(QUALITY_NAMES)  # a prior's length: [t (3), quality]
REACH_QUANTILE = 0.9  # reach_m: this quantile of the surface points' range
QUALITY_COLUMN = {name: 3 + i for i, name in enumerate(QUALITY_NAMES)}  # each one's column in a prior (t, quality)
INLIER_SHARE = QUALITY_COLUMN["inlier_share"]
# A step saw the forward motion where its alignment matched points and its probe kept less than
# this share of the shift (without the probe, where it matched points).
SAW_FORWARD_RETAINED_X = 0.5
# The probe's two solves (LidarPriorConfig.probe_shift_m): this many Gauss-Newton iterations on
# every PROBE_POINT_STRIDE-th point (a share of the start kept, not a translation).
PROBE_ITERATIONS = 4
PROBE_POINT_STRIDE = 4
# A step without gyro samples solves its rotation from every this-many-th surface point (the
# translation then from all of them, with that rotation).
ROTATION_POINT_STRIDE = 2
# Where a step with gyro samples takes its rotation from (LidarPriorConfig.rotation).
ROTATIONS = ("gyro", "scans", "scans_yaw")
# A step with gyro samples keeps the gyro's rotation where the scans' (or the gyro's turned by
# their yaw) is further from it than this: about 5x the simulated gyro's error a step (0.028 deg
# on average); the scans' started from the gyro's err at most 0.073 deg on the held-out static
# clear noon and 0.053 on its rainy night (bench.lidar_rotation), but up to 0.42 at rest in the
# tests' foggy drive, and 0.15 on the second step of a stream (aligned with an undeskewed sweep).
SCANS_ROTATION_GATE_DEG = 0.15


@dataclass(frozen=True)
class LidarPriorConfig:
    iterations: int = 8
    gate_start_m: float = 1.0  # point-to-plane residual gate of the first iteration
    gate_end_m: float = 0.2  # ... and of the last (shrinking geometrically)
    max_point_distance_m: float = 3.0  # associated points farther apart than this are ignored
    damping: float = 1.0  # added to the information along each axis (unit-normal points)
    smooth_rel: float = 0.03  # range agreement with the scan-line neighbours, relative ...
    smooth_abs_m: float = 0.05  # ... plus absolute
    # Which neighbours a previous point needs to count: "all", it and the 3x3 block around it on
    # surfaces, its normal from both sides; "one", it and one horizontal and one vertical
    # neighbour on surfaces, its normal from those (one-sided where the other is none). Rain that
    # drops a quarter of the returns leaves "all" 0.7 % of the surface points (docs/frontend.md, "The
    # LiDAR in heavy rain with traffic").
    neighbours: str = "all"
    # Returns nearer than this are left out of both scans. Near the car the scan holds fog
    # backscatter and the cars that keep pace (still in the sensor's frame), and the near road;
    # on the held-out drives they bias the summed step length by -0.4 to +0.4 % (docs/frontend.md, "The
    # LiDAR prior's near returns"). 0: every return.
    min_range_m: float = 0.0
    # Where fewer returns than this lie beyond min_range_m (dense fog leaves little beyond a few
    # metres), the cut comes nearer, to the range of the min_range_keep-th farthest return. 0: a
    # fixed cut.
    min_range_keep: int = 0
    # Where > 0, the alignment is solved twice more, briefly (PROBE_ITERATIONS, PROBE_POINT_STRIDE),
    # from its start and from this far ahead (along the previous body's x), and start_retained_x
    # says how much of the shift survived. 0: no probe.
    probe_shift_m: float = 0.0
    # Where a step with gyro samples takes its rotation (ROTATIONS): "gyro", the gyro's, the sweep
    # as the sensor gave it (what checkpoints saved before the setting existed load with);
    # "scans", the scans' (rotation_from_scans started from the gyro's, the sweep first deskewed
    # by it and the previous step's translation); "scans_yaw", the gyro's with the yaw (about
    # the LiDAR's z) of that solve. The translation is then solved with that rotation. A step
    # without gyro samples takes the scans' in any case (step_without_gyro).
    rotation: str = "gyro"

    def __post_init__(self):
        if self.neighbours not in ("all", "one"):
            raise ValueError(f"LidarPriorConfig.neighbours is 'all' or 'one', not {self.neighbours!r}")
        if isinstance(self.min_range_m, bool) or not isinstance(self.min_range_m, (int, float)) or not self.min_range_m >= 0.0:
            raise ValueError(f"LidarPriorConfig.min_range_m is a range in m >= 0, not {self.min_range_m!r}")
        if isinstance(self.min_range_keep, bool) or not isinstance(self.min_range_keep, int) or self.min_range_keep < 0:
            raise ValueError(f"LidarPriorConfig.min_range_keep is a count of returns >= 0, not {self.min_range_keep!r}")
        if isinstance(self.probe_shift_m, bool) or not isinstance(self.probe_shift_m, (int, float)) or not self.probe_shift_m >= 0.0:
            raise ValueError(f"LidarPriorConfig.probe_shift_m is a distance in m >= 0, not {self.probe_shift_m!r}")
        if self.rotation not in ROTATIONS:
            raise ValueError(f"LidarPriorConfig.rotation is one of {', '.join(ROTATIONS)}, not {self.rotation!r}")


def surface_mask(vertex: torch.Tensor, cfg: LidarPriorConfig) -> torch.Tensor:
    """(B, H, W) bool: pixels with a return whose range agrees with both horizontal neighbours.
    Fog backscatter and rain clutter return at random short ranges, pixel by pixel; surfaces
    (road, walls, cars) change range smoothly along a scan line."""
    v = vertex.float()
    r = (v * v).sum(1).sqrt()  # (B, H, W)
    tol = cfg.smooth_rel * r + cfg.smooth_abs_m
    left, right = torch.roll(r, 1, 2), torch.roll(r, -1, 2)
    return (r > 0) & ((r - left).abs() < tol) & ((r - right).abs() < tol)


def _project(q: torch.Tensor, proj: ProjectionConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel index (B, P) into the flattened image and whether it falls inside, for points
    q (B, P, 3) in the sensor frame; the same mapping as projection.spherical_projection."""
    H, W = proj.height, proj.width
    x, y, z = q.unbind(-1)  # (B, P) each
    r = (x * x + y * y + z * z).sqrt_().clamp_(min=1e-6)
    yaw = torch.atan2(y, x)
    pitch = torch.asin((z / r).clamp_(-1.0, 1.0))
    fov_up, fov_down = np.radians(proj.fov_up_deg), np.radians(proj.fov_down_deg)
    u = torch.floor(0.5 * (1.0 - yaw / np.pi) * W).long() % W
    v = torch.floor((fov_up - pitch) / (fov_up - fov_down) * H).long()
    inside = (v >= 0) & (v < H) & (r > 1e-3)
    return v.clamp_(0, H - 1) * W + u, inside


@torch.no_grad()
def translation_prior(
    vertex_prev: torch.Tensor, normal_prev: torch.Tensor, vertex_curr: torch.Tensor, R_prev_curr: torch.Tensor,
    t_start: torch.Tensor | None = None, proj: ProjectionConfig | None = None, cfg: LidarPriorConfig = LidarPriorConfig(),
    inputs: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation t (B, 3) of T_prev_curr (metres) and quality (B, SOLVE_QUALITY).

    vertex_prev, normal_prev, vertex_curr: (B, 3, H, W) in metres (zeros where empty);
    R_prev_curr: (B, 3, 3) the rotation taken as known; t_start: (B, 3) where to start (zeros);
    inputs: their alignment_inputs where the caller has them already (None: built here).
    """
    B, _, H, W = vertex_prev.shape
    proj = proj or ProjectionConfig(height=H, width=W)
    if (proj.height, proj.width) != (H, W):
        raise ValueError(f"vertex images are {H}x{W} but the projection is {proj.height}x{proj.width}")
    table, has_surface = inputs or alignment_inputs(vertex_prev, normal_prev, vertex_curr, cfg)
    seen_share, reach_m = scan_extent(vertex_curr, has_surface)
    p, has_curr = _surface_points(vertex_curr, has_surface)
    rp = p @ R_prev_curr.float().transpose(1, 2)  # (B, P, 3) rotated into the previous frame
    t0 = torch.zeros(B, 3, device=p.device) if t_start is None else t_start.float().clone()
    eye = torch.eye(3, device=p.device)

    def associate(t: torch.Tensor, gate: float, rp=rp, has_curr=has_curr) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return _associate(table, rp + t[:, None], has_curr, gate, proj, cfg)

    def solve(t0: torch.Tensor, iterations: int, points: slice = slice(None)) -> torch.Tensor:
        t = t0.clone()
        rp_used, has_used = rp[:, points], has_curr[:, points]  # (B, P', 3), (B, P'): the points this solve aligns
        for gate in np.geomspace(cfg.gate_start_m, cfg.gate_end_m, iterations):
            w, r, n = associate(t, gate, rp_used, has_used)
            # Gauss-Newton with a pull towards the start: (sum w n n^T + d I) dt = -(sum w n r + d (t - t0)).
            Hm = torch.einsum("bp,bpi,bpj->bij", w, n, n) + cfg.damping * eye
            g = torch.bmm(n.transpose(1, 2), (w * r)[..., None])[..., 0] + cfg.damping * (t - t0)  # (B, 3): the einsum bp,bpi,bp->bi
            t = t - torch.linalg.solve(Hm, g[..., None])[..., 0]
        return t

    t = solve(t0, cfg.iterations)
    retained_x = torch.zeros(B, device=p.device)
    if cfg.probe_shift_m > 0:
        # The same solve started probe_shift_m further forward (fewer iterations, every few
        # points: a share, not a solution), against one from the same start on the same points.
        shift = torch.zeros_like(t0)
        shift[:, 0] = cfg.probe_shift_m
        points = slice(None, None, PROBE_POINT_STRIDE)
        shifted, unshifted = solve(t0 + shift, PROBE_ITERATIONS, points), solve(t0, PROBE_ITERATIONS, points)
        retained_x = (shifted[:, 0] - unshifted[:, 0]) / cfg.probe_shift_m
    # Quality at the solution, with the last gate.
    w, r, n = associate(t, cfg.gate_end_m)
    count = w.sum(-1).clamp(min=1.0)
    valid = has_curr.float().sum(-1).clamp(min=1.0)  # (B,) surface points of the current scan
    info = torch.einsum("bp,bpi,bpi->bi", w, n, n)  # (B, 3) information along x, y, z
    quality = torch.stack([w.sum(-1) / valid, ((w * r**2).sum(-1) / count).sqrt(), *torch.log1p(info).unbind(-1), valid / (H * W), seen_share, reach_m, retained_x], dim=-1)
    return t, quality


@torch.no_grad()
def rotation_from_scans(
    vertex_prev: torch.Tensor, normal_prev: torch.Tensor, vertex_curr: torch.Tensor, R_start: torch.Tensor, t_start: torch.Tensor,
    proj: ProjectionConfig, cfg: LidarPriorConfig = LidarPriorConfig(), inputs: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """R_prev_curr (B, 3, 3) from the scans alone, for a step without gyro samples: projective
    point-to-plane alignment in all six degrees of freedom (the translation's association, gates
    and iterations), from R_start (B, 3, 3) and t_start (B, 3); the translation it finds is left to
    translation_prior, which solves it again with this rotation. Images and inputs as translation_prior's."""
    table, has_surface = inputs or alignment_inputs(vertex_prev, normal_prev, vertex_curr, cfg)
    p, has_curr = _surface_points(vertex_curr, has_surface)  # (B, P, 3), (B, P)
    p, has_curr = p[:, ::ROTATION_POINT_STRIDE], has_curr[:, ::ROTATION_POINT_STRIDE]
    R, t = R_start.float().clone(), t_start.float().clone()
    damping = cfg.damping * torch.eye(6, device=p.device)
    for gate in np.geomspace(cfg.gate_start_m, cfg.gate_end_m, cfg.iterations):
        q = p @ R.transpose(1, 2) + t[:, None]  # (B, P, 3) current points in the previous frame
        w, r, n = _associate(table, q, has_curr, gate, proj, cfg)
        # Gauss-Newton on T <- (Exp(w), dt) T: d r / d(w, dt) = [q x n, n].
        J = torch.cat([torch.cross(q, n, dim=-1), n], dim=-1)  # (B, P, 6)
        H = torch.einsum("bp,bpi,bpj->bij", w, J, J) + damping
        g = torch.bmm(J.transpose(1, 2), (w * r)[..., None])[..., 0]  # (B, 6): the einsum bp,bpi,bp->bi
        delta = -torch.linalg.solve(H, g[..., None])[..., 0]  # (B, 6)
        dR = so3_exp(delta[:, :3])  # (B, 3, 3)
        R, t = dR @ R, (dR @ t[..., None])[..., 0] + delta[:, 3:]
    return R


def rotation_between_deg(rotvec_a: np.ndarray, rotvec_b: np.ndarray) -> float:
    """The angle (deg) of the rotation between two rotations given as rotation vectors."""
    return float(np.degrees(np.linalg.norm(geometry.so3_log(geometry.so3_exp(rotvec_a).T @ geometry.so3_exp(rotvec_b)))))


def gyro_with_scans_yaw(rotvec_gyro: np.ndarray, rotvec_scans: np.ndarray) -> np.ndarray:
    """The gyro's rotation (a rotation vector, R_prev_curr) turned about its z axis by the scans'
    yaw against it: R_gyro Exp(z [Log(R_gyro^T R_scans)]_z). The scans' roll and pitch are left:
    in rain their pitch drifts (0.0024 deg a step on the held-out static rainy night, 0.0008 at
    clear noon; bench.lidar_rotation) where the gyro's does not, while their yaw errs less."""
    R_gyro = geometry.so3_exp(np.asarray(rotvec_gyro, np.float64))
    yaw = geometry.so3_log(R_gyro.T @ geometry.so3_exp(np.asarray(rotvec_scans, np.float64)))[2]
    return geometry.so3_log(R_gyro @ geometry.so3_exp(np.array([0.0, 0.0, yaw])))


def alignment_inputs(vertex_prev: torch.Tensor, normal_prev: torch.Tensor, vertex_curr: torch.Tensor, cfg: LidarPriorConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """What an alignment of a scan pair reads, built once for a step that solves the rotation and
    then the translation: the previous scan's table (B, HW, 7) and the current scan's surface
    pixels (B, HW), from (B, 3, H, W) images."""
    return _previous_table(vertex_prev, normal_prev, cfg), surface_mask(vertex_curr, cfg).flatten(1)


def _previous_table(vertex_prev: torch.Tensor, normal_prev: torch.Tensor, cfg: LidarPriorConfig) -> torch.Tensor:
    """(B, HW, 7) what each pixel of the previous scan gives a point projected onto it: its
    point (3), normal (3) and whether it counts (1), from (B, 3, H, W) vertex and normal images."""
    a_all = vertex_prev.float().flatten(2).transpose(1, 2).contiguous()  # (B, HW, 3) previous points
    n_all = normal_prev.float().flatten(2).transpose(1, 2).contiguous()  # (B, HW, 3) their normals
    smooth_prev = surface_mask(vertex_prev, cfg)  # (B, H, W)
    # A previous point counts where it and the neighbours its normal came from lie on surfaces.
    if cfg.neighbours == "one":
        horizontal = torch.roll(smooth_prev, 1, 2) | torch.roll(smooth_prev, -1, 2)
        vertical = F.pad(smooth_prev[:, 1:], (0, 0, 0, 1)) | F.pad(smooth_prev[:, :-1], (0, 0, 1, 0))
        around = smooth_prev & horizontal & vertical
    else:
        around = smooth_prev & torch.roll(smooth_prev, 1, 2) & torch.roll(smooth_prev, -1, 2)
        around = around & F.pad(around[:, 1:], (0, 0, 0, 1)) & F.pad(around[:, :-1], (0, 0, 1, 0))
    has_prev = around.flatten(1) & (n_all.abs().sum(-1) > 0.5)  # (B, HW)
    return torch.cat([a_all, n_all, has_prev[..., None].float()], dim=-1)


def _surface_points(vertex_curr: torch.Tensor, has_surface: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The current scan's points (B, P, 3) and which lie on surfaces (B, P), from its (B, 3, H, W)
    vertex image and its surface pixels (B, HW); pixels no scan of the batch has are left out
    (all empty ones when B = 1)."""
    p = vertex_curr.float().flatten(2).transpose(1, 2).contiguous()  # (B, HW, 3) current points
    used = has_surface.any(0)
    return p[:, used], has_surface[:, used]


def _associate(
    table: torch.Tensor, q: torch.Tensor, has_curr: torch.Tensor, gate: float, proj: ProjectionConfig, cfg: LidarPriorConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weights (B, P) of the pairs inside the gate, their point-to-plane residuals (B, P) and
    normals (B, P, 3), for current points q (B, P, 3) moved into the previous frame."""
    idx, inside = _project(q, proj)
    B, HW = table.shape[:2]
    flat = idx + torch.arange(B, device=idx.device)[:, None] * HW  # (B, P) rows of the batch's tables stacked
    g = table.reshape(B * HW, 7).index_select(0, flat.flatten()).view(*idx.shape, 7)  # (B, P, 7)
    a, n = g[..., :3], g[..., 3:6]
    d = q - a
    dx, dy, dz = d.unbind(-1)
    nx, ny, nz = n.unbind(-1)
    ok = has_curr & inside & (g[..., 6] > 0) & ((dx * dx + dy * dy + dz * dz) < cfg.max_point_distance_m**2)
    r = nx * dx + ny * dy + nz * dz  # (B, P) point-to-plane residual
    return (ok & (r.abs() < gate)).float(), r, n


def scan_extent(vertex: torch.Tensor, surface: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(seen_share, reach_m), each (B,), of scans vertex (B, 3, H, W) with their surface pixels
    surface (B, H * W): the share of azimuth columns with any return, and the REACH_QUANTILE
    quantile of the surface points' range (0 without any)."""
    v = vertex.float()
    r = (v * v).sum(1).sqrt()  # (B, H, W)
    seen_share = (r > 0).any(dim=1).float().mean(dim=1)
    reach = [_quantile(rb[sb], REACH_QUANTILE) if sb.any() else rb.new_zeros(()) for rb, sb in zip(r.flatten(1), surface)]
    return seen_share, torch.stack(reach)


def _quantile(x: torch.Tensor, q: float) -> torch.Tensor:
    """torch.quantile(x, q) of a 1-D tensor (linear interpolation, the same bits) from two
    selections instead of a sort: a scan's 50k ranges in 0.7 ms instead of 5 (once a frame)."""
    rank = torch.tensor(q, dtype=x.dtype) * (x.numel() - 1)
    below = int(rank.floor())
    above = min(below + 1, x.numel() - 1)
    return torch.lerp(torch.kthvalue(x, below + 1).values, torch.kthvalue(x, above + 1).values, rank - below)


def prior_projection(lidar: LidarModel | None, columns: int = 1024) -> ProjectionConfig:
    """One row per beam (the field of view widened by half a beam spacing each side, so each
    beam falls mid-row) and `columns` columns: at this resolution a pixel holds about one return,
    so isolated clutter (fog backscatter, rain drops) does not hide the surface behind it the
    way it does in the network's coarse image, where the nearest of several returns wins."""
    lidar = lidar or LidarModel()
    half = 0.5 * (lidar.fov_up_deg - lidar.fov_down_deg) / max(lidar.beams - 1, 1)
    return ProjectionConfig(height=lidar.beams, width=columns, fov_up_deg=lidar.fov_up_deg + half, fov_down_deg=lidar.fov_down_deg - half, max_range_m=lidar.max_range_m)


def beyond_min_range(points: np.ndarray, cfg: LidarPriorConfig) -> np.ndarray:
    """(N,) bool: the returns of a scan (N, >=3) that the prior takes, those beyond the cut."""
    range_sq = np.einsum("ij,ij->i", points[:, :3], points[:, :3])  # (N,)
    cut_sq = cfg.min_range_m**2
    if 0 < cfg.min_range_keep and int((range_sq >= cut_sq).sum()) < cfg.min_range_keep:
        # The keep-th farthest return's range, or every return where the scan has fewer.
        k = len(range_sq) - cfg.min_range_keep
        cut_sq = float(np.partition(range_sq, k)[k]) if k > 0 else 0.0
    return range_sq >= cut_sq


def scan_images(points: np.ndarray | None, proj: ProjectionConfig, cfg: LidarPriorConfig = LidarPriorConfig()) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(vertex, normal) (3, H, W) float32 tensors in metres of a scan's returns beyond
    `cfg.min_range_m` (nearer where fewer than `cfg.min_range_keep` lie beyond it), None without
    any; the normals as `cfg.neighbours` asks (from every return around, or from the surfaces
    around)."""
    if points is not None and cfg.min_range_m > 0:
        points = points[beyond_min_range(points, cfg)]
    if points is None or len(points) == 0:
        return None
    vertex, mask = spherical_projection(points, proj)
    if not mask.any():
        return None
    vertex_chw = torch.from_numpy(vertex.transpose(2, 0, 1).copy())
    if cfg.neighbours == "one":
        normal = normals_from_vertex(vertex, mask & surface_mask(vertex_chw[None], cfg)[0].numpy(), one_sided=True)
    else:
        normal = normals_from_vertex(vertex, mask)
    return vertex_chw, torch.from_numpy(normal.transpose(2, 0, 1).copy())


class LidarTranslationPrior:
    """Streaming: `step(points, rotvec_prev_curr) -> (PRIOR_WIDTH,)` float32 [t (3), quality] of the
    motion from the previous scan to this one (zeros when either scan is missing, or for the
    first, but for the start's age). Each solve starts from the previous step's translation."""

    def __init__(self, lidar: LidarModel | None = None, columns: int = 1024, cfg: LidarPriorConfig = LidarPriorConfig()):
        self.proj = prior_projection(lidar, columns)
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[torch.Tensor, torch.Tensor] | None = None
        self._t_prev, self._rotvec_prev, self._start_age = torch.zeros(1, 3), np.zeros(3), 0.0

    def step(self, points: np.ndarray | None, rotvec_prev_curr: np.ndarray) -> np.ndarray:
        return self._step(scan_images(points, self.proj, self.cfg), rotvec_prev_curr)

    def step_with_gyro(
        self, points: np.ndarray | None, rotvec_gyro: np.ndarray, point_times_s: np.ndarray | None = None, dt_s: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray, str]:
        """(row, rotation vector the translation was solved with, where it came from: "gyro",
        "lidar" or "gyro_lidar_yaw") of a step with the gyro's rotation, as cfg.rotation asks:
        the gyro's (step); the scans', solved from the gyro's on the sweep deskewed by it (points'
        times in s from the stamp, the step's length); or the gyro's turned by the scans' yaw.
        The gyro's where either scan is missing or the scans' is over SCANS_ROTATION_GATE_DEG
        from it."""
        rotvec_gyro = np.asarray(rotvec_gyro, np.float64)
        if self.cfg.rotation == "gyro":
            return self.step(points, rotvec_gyro), rotvec_gyro, "gyro"
        current, rotvec, inputs = self._scans_rotation(points, point_times_s, dt_s, rotvec_gyro)
        source = "lidar"
        if rotvec is not None and self.cfg.rotation == "scans_yaw":
            rotvec, source = gyro_with_scans_yaw(rotvec_gyro, rotvec), "gyro_lidar_yaw"
        if rotvec is None or rotation_between_deg(rotvec_gyro, rotvec) > SCANS_ROTATION_GATE_DEG:
            rotvec, source = rotvec_gyro, "gyro"
        return self._step(current, rotvec, inputs), rotvec, source

    def step_without_gyro(
        self, points: np.ndarray | None, point_times_s: np.ndarray | None = None, dt_s: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """As step, where the step has no gyro samples: the rotation from the scans first
        (rotation_from_scans, started from the previous step's motion), then the translation with
        it. (row, rotation vector), the rotation None where either scan is missing. With the
        points' times (s from the stamp) and the step's length, the scan is first deskewed by the
        previous step's motion: a sweep taken while driving is sheared, and the shear reads as a
        turn (0.003 deg a step of yaw on a held-out drive; 0.0003 deskewed)."""
        current, rotvec, inputs = self._scans_rotation(points, point_times_s, dt_s, self._rotvec_prev)
        return self._step(current, np.zeros(3) if rotvec is None else rotvec, inputs), rotvec

    def _scans_rotation(
        self, points: np.ndarray | None, point_times_s: np.ndarray | None, dt_s: float, rotvec_start: np.ndarray,
    ) -> tuple[tuple[torch.Tensor, torch.Tensor] | None, np.ndarray | None, tuple[torch.Tensor, torch.Tensor] | None]:
        """The current scan's images, its sweep first deskewed by the start rotation and the
        previous step's translation, the rotation the scans give from that start and the
        alignment's inputs, for the translation's solve to read again (both None where either
        scan is missing)."""
        if points is not None and point_times_s is not None and len(point_times_s) == len(points) and self._prev is not None and dt_s > 0:
            T_prev_curr = geometry.make_pose(geometry.so3_exp(rotvec_start), self._t_prev[0].double().numpy())
            xyz = motion_compensate(points[:, :3], point_times_s, T_prev_curr, dt_s)
            points = np.concatenate([xyz, points[:, 3:]], axis=1).astype(points.dtype)
        current = scan_images(points, self.proj, self.cfg)
        if self._prev is None or current is None:
            return current, None, None
        R_start = torch.from_numpy(geometry.so3_exp(rotvec_start))[None].float()
        inputs = alignment_inputs(self._prev[0][None], self._prev[1][None], current[0][None], self.cfg)
        R = rotation_from_scans(self._prev[0][None], self._prev[1][None], current[0][None], R_start, self._t_prev, self.proj, self.cfg, inputs)
        return current, geometry.so3_log(R[0].double().numpy()), inputs

    def _step(
        self, current: tuple[torch.Tensor, torch.Tensor] | None, rotvec_prev_curr: np.ndarray, inputs: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> np.ndarray:
        prev, self._prev = self._prev, current
        row = np.zeros(PRIOR_WIDTH, np.float32)
        if prev is None or current is None:
            self._t_prev = torch.zeros(1, 3)
        else:
            R = torch.from_numpy(geometry.so3_exp(np.asarray(rotvec_prev_curr, np.float64)))[None].float()
            t, quality = translation_prior(prev[0][None], prev[1][None], current[0][None], R, self._t_prev, self.proj, self.cfg, inputs)
            self._t_prev = t
            row[: 3 + SOLVE_QUALITY] = torch.cat([t[0], quality[0]]).numpy()
        self._rotvec_prev = np.asarray(rotvec_prev_curr, np.float64)
        row[QUALITY_COLUMN["start_age_steps"]] = self._start_age
        self._start_age = next_start_age(self._start_age, row)
        return row


def saw_forward_motion(prior: np.ndarray) -> bool:
    """Whether the alignment of a prior (PRIOR_WIDTH,) matched points and pinned the forward motion."""
    return bool(prior[INLIER_SHARE] > 0 and prior[QUALITY_COLUMN["start_retained_x"]] < SAW_FORWARD_RETAINED_X)


def next_start_age(age: float, prior: np.ndarray) -> float:
    """The start age of the step after a prior (PRIOR_WIDTH,) whose start was `age` steps old: 0
    where this one saw the forward motion (the next solve starts from it), else one step older."""
    return 0.0 if saw_forward_motion(prior) else age + 1.0


def start_ages(priors: np.ndarray) -> np.ndarray:
    """(N,) the start ages of a sequence's priors (N, PRIOR_WIDTH) as the stream counts them (the
    age column itself is not read): 0 for the first row, then one more per step since a step saw
    the forward motion (a missing scan or the sequence's start did not)."""
    ages = np.zeros(len(priors), np.float32)
    for i in range(1, len(priors)):
        ages[i] = next_start_age(float(ages[i - 1]), priors[i - 1])
    return ages


def sequence_lidar_priors(seq: Sequence, rot_priors: np.ndarray, columns: int = 1024, cfg: LidarPriorConfig = LidarPriorConfig()) -> np.ndarray:
    """(N, PRIOR_WIDTH) float32: row i is the prior of the motion from frame i - 1 to frame i (zeros for
    frame 0 and where a scan is missing), given the gyro rotations of the same steps."""
    return sequence_lidar_motion(seq, rot_priors, columns, cfg)[0]


def sequence_lidar_motion(
    seq: Sequence, rot_priors: np.ndarray, columns: int = 1024, cfg: LidarPriorConfig = LidarPriorConfig(), has_gyro: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The priors (N, PRIOR_WIDTH) float32 and the rotations (N, 3) float32 their translations
    were solved with, as the stream gives them: the gyro's rot_priors (or the scans' where
    cfg.rotation says so, LidarTranslationPrior.step_with_gyro), and where has_gyro (N,) bool
    says a step had no gyro samples the scans' (step_without_gyro; zeros where a scan is
    missing). has_gyro None: every step had them."""
    prior = LidarTranslationPrior(seq.calibration.lidar, columns, cfg)
    dts_s = np.diff(np.asarray(seq.stamps_ns, np.int64), prepend=np.int64(seq.stamps_ns[0])) * 1e-9  # (N,) 0 for frame 0
    rows, rotations = [], []
    for i, frame in enumerate(seq.frames):
        if i > 0 and has_gyro is not None and not has_gyro[i]:
            row, rotvec = prior.step_without_gyro(frame.points, frame.point_times_s, float(dts_s[i]))
            rotvec = np.zeros(3) if rotvec is None else rotvec
        else:
            row, rotvec, _ = prior.step_with_gyro(frame.points, rot_priors[i], frame.point_times_s, float(dts_s[i]))
        rows.append(row)
        rotations.append(rotvec)
    return np.stack(rows), np.stack(rotations).astype(np.float32)


def prior_features(prior: torch.Tensor) -> torch.Tensor:
    """(..., PRIOR_FEATURES) network input from priors (..., PRIOR_WIDTH) [t, quality]: the
    translation and the first six quality columns, scaled to about unit size."""
    scale = torch.tensor([1.0, 1.0, 1.0, 1.0, 10.0, 0.1, 0.1, 0.1, 1.0], device=prior.device, dtype=prior.dtype)
    return prior[..., :PRIOR_FEATURES] * scale
