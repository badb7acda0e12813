"""Human-readable and JSON renderings of results."""

from __future__ import annotations

import json
from pathlib import Path

from a2do_slam.trajectory_io import atomic_write_text


def write_json(path: Path | str, data: dict) -> None:
    """Write JSON atomically: the file is complete or absent."""
    atomic_write_text(Path(path), json.dumps(data, indent=2) + "\n")


def format_metrics(m: dict) -> str:
    lines = [
        f"matched poses: {m['matched_poses']}   alignment: {m['alignment']}"
        + (f" (scale {m['alignment_transform']['scale']:.6f})" if m["alignment"] == "sim3" else ""),
        f"APE (m):        rmse {m['ape']['rmse']:.6f}  mean {m['ape']['mean']:.6f}  median {m['ape']['median']:.6f}  max {m['ape']['max']:.6f}",
        f"RPE ({m['rpe_delta_frames']} frame):  trans {m['rpe_trans_m']:.6f} m  rot {m['rpe_rot_deg']:.6f} deg  (means over {m['rpe_trans']['count']} pairs)",
    ]
    d = m.get("rpe_by_distance")
    if d:
        lines.append(
            f"RPE ({d['delta_m']:g} m):    trans rmse {d['trans_m']['rmse']:.6f} m  rot rmse {d['rot_deg']['rmse']:.6f} deg  ({d['trans_m']['count']} pairs)"
        )
    if m.get("t_rel_pct") is not None:
        lines.append(
            f"KITTI:          t_rel {m['t_rel_pct']:.4f} %  r_rel {m['r_rel_deg_per_100m']:.4f} deg/100m  ({m['kitti']['segments']} segments)"
        )
    else:
        lines.append("KITTI:          path under 100 m, no segment to evaluate")
    return "\n".join(lines)
