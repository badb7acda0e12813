"""Human-readable and JSON renderings of results."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def write_json(path: Path | str, data: dict) -> None:
    """Write JSON atomically: the file is complete or absent."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
