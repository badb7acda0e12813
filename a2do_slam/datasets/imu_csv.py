"""IMU CSV files in EuRoC's column order: stamp_ns, gyro x y z (rad/s), accel x y z (m/s^2).

EuRoC's `imu0/data.csv` and the simulator's `imu.csv` share this layout. Bad rows (NaN, a stamp
not after the previous one) are skipped with one warning that counts them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from a2do_slam.errors import DataError
from a2do_slam.types import ImuSamples

log = logging.getLogger(__name__)

IMU_CSV_HEADER = "#timestamp [ns],w_x [rad s^-1],w_y [rad s^-1],w_z [rad s^-1],a_x [m s^-2],a_y [m s^-2],a_z [m s^-2]"


def read_imu_csv(path: Path | str) -> ImuSamples:
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "IMU file not found")
    stamps, values = [], []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 7:
            raise DataError(path, f"line {line_no}: {len(parts)} columns, expected 7 (stamp_ns, gyro xyz, accel xyz)")
        try:
            stamps.append(int(parts[0]))
            values.append([float(p) for p in parts[1:]])
        except ValueError:
            raise DataError(path, f"line {line_no}: not numbers") from None
    if not stamps:
        raise DataError(path, "no IMU samples")
    stamps_ns = np.array(stamps, dtype=np.int64)
    data = np.array(values, dtype=np.float64)
    finite = np.all(np.isfinite(data), axis=1)
    keep = finite.copy()
    last = None
    for i in range(len(stamps_ns)):
        if not keep[i]:
            continue
        if last is not None and stamps_ns[i] <= last:
            keep[i] = False
        else:
            last = stamps_ns[i]
    if not keep.all():
        log.warning(
            "%s: skipped %d IMU samples (%d non-finite, %d with a stamp not after the previous one)",
            path, int((~keep).sum()), int((~finite).sum()), int((~keep).sum() - (~finite).sum()),
        )
    return ImuSamples(stamps_ns[keep], data[keep, 0:3], data[keep, 3:6])


def write_imu_csv(path: Path | str, imu: ImuSamples) -> None:
    lines = [IMU_CSV_HEADER]
    for stamp, w, a in zip(imu.stamps_ns, imu.gyro_rad_s, imu.accel_m_s2):
        lines.append(f"{int(stamp)}," + ",".join(f"{v:.9g}" for v in (*w, *a)))
    Path(path).write_text("\n".join(lines) + "\n")
