"""KITTI raw OXTS records (`oxts/data/*.txt` + `timestamps.txt`) as an IMU stream.

Each record has 30 numbers (see KITTI's dataformat.txt). The IMU frame is the OXTS vehicle frame
(x forward, y left, z up): accelerations ax, ay, az and angular rates wx, wy, wz are measured in it.
The af/al/au and wf/wl/wu columns are in a levelled frame and are not used as IMU measurements.

The gyro is checked against the OXTS's own attitude (roll, pitch, yaw: the INS's solution, aided by
GPS): where the two rotations over GYRO_CHECK_WINDOW_S differ by more than GYRO_CHECK_MAX_DEG,
the records of that window are dropped with a warning, and the run takes those steps' rotation
from the scans as where the stream has a gap.
"""

from __future__ import annotations

import calendar
import logging
import time
from pathlib import Path

import numpy as np

from a2do_slam import geometry
from a2do_slam.errors import DataError
from a2do_slam.types import ImuSamples

log = logging.getLogger(__name__)

OXTS_FIELDS = 30
COL_VF, COL_VL, COL_VU = 8, 9, 10
COL_AX, COL_AY, COL_AZ = 11, 12, 13
COL_WX, COL_WY, COL_WZ = 17, 18, 19
COL_ROLL, COL_PITCH, COL_YAW = 3, 4, 5
COL_POSMODE, COL_VELMODE, COL_ORIMODE = 27, 28, 29

# Over any second the gyro's rotation and the attitude's agree to 1.5 deg at most on the drive of
# KITTI 07 (2011_09_30_drive_0027; median 0.20 over its 1096 windows). The drive of KITTI 00
# (2011_10_03_drive_0027) starts with wx and wy at 10-11 deg/s, falling to 0 over 1.4 s, while
# its roll and pitch change by under 0.6 deg/s: 11.6 deg apart over its first second; 53 of its
# 4534 windows are over 4 deg, in five stretches (104 records). Against the ground truth its gyro
# errs 0.46 deg in a median step that touches them (1.5 deg in the first), 0.11 in the others'.
GYRO_CHECK_WINDOW_S = 1.0
GYRO_CHECK_MAX_DEG = 4.0

# KITTI raw calib_imu_to_velo.txt (2011_09_26; reported the same for the other dates):
# X_velo = R X_imu + T.
DEFAULT_T_VELO_IMU = np.array(
    [
        [9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01],
        [-7.854027e-04, 9.998898e-01, -1.482298e-02, 3.195559e-01],
        [2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def parse_oxts_timestamp_ns(text: str) -> int:
    """'2011-09-30 12:40:25.563828560' -> ns since the epoch (the clock's own zone; only
    differences are used)."""
    date_time, _, frac = text.strip().partition(".")
    seconds = calendar.timegm(time.strptime(date_time, "%Y-%m-%d %H:%M:%S"))
    return seconds * 1_000_000_000 + int((frac + "000000000")[:9])


def find_oxts_dir(path: Path) -> Path:
    """The folder holding data/ and timestamps.txt (accepts the drive folder or its oxts/)."""
    path = Path(path)
    for candidate in (path, path / "oxts"):
        if (candidate / "data").is_dir() and (candidate / "timestamps.txt").is_file():
            return candidate
    raise DataError(path, "not an OXTS folder: expected data/*.txt and timestamps.txt")


def read_calib_imu_to_velo(path: Path) -> np.ndarray:
    """T_velo_imu from a KITTI raw calib_imu_to_velo.txt ('R: 9 numbers', 'T: 3 numbers')."""
    values = {}
    for line in Path(path).read_text().splitlines():
        key, sep, rest = line.partition(":")
        if sep and key.strip() in ("R", "T"):
            values[key.strip()] = np.array([float(v) for v in rest.split()])
    if "R" not in values or "T" not in values or values["R"].size != 9 or values["T"].size != 3:
        raise DataError(path, "expected lines 'R:' with 9 numbers and 'T:' with 3")
    T = np.eye(4)
    T[:3, :3] = values["R"].reshape(3, 3)
    T[:3, 3] = values["T"]
    return T


def read_oxts_rows(oxts_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Every record of an OXTS folder (find_oxts_dir's) as it is: stamps (N,) int64 ns and the
    30 numbers of each (N, 30), in the records' order."""
    stamps_file = oxts_dir / "timestamps.txt"
    stamp_lines = [s for s in stamps_file.read_text().splitlines() if s.strip()]
    files = sorted((oxts_dir / "data").glob("*.txt"))
    if len(files) != len(stamp_lines):
        raise DataError(stamps_file, f"{len(stamp_lines)} timestamps for {len(files)} records in data/")
    stamps_ns = np.empty(len(files), dtype=np.int64)
    rows = np.empty((len(files), OXTS_FIELDS))
    for i, (file, stamp_text) in enumerate(zip(files, stamp_lines)):
        try:
            stamps_ns[i] = parse_oxts_timestamp_ns(stamp_text)
        except ValueError:
            raise DataError(stamps_file, f"line {i + 1}: not a timestamp: {stamp_text!r}") from None
        fields = file.read_text().split()
        if len(fields) != OXTS_FIELDS:
            raise DataError(file, f"{len(fields)} fields, an OXTS record has {OXTS_FIELDS}", frame=i)
        rows[i] = [float(v) for v in fields]
        if not np.all(np.isfinite(rows[i])):
            raise DataError(file, "NaN or Inf in the record", frame=i)
    return stamps_ns, rows


def interpolated_records(rows: np.ndarray) -> np.ndarray:
    """(N,) bool: the records of (N, 30) `rows` that the synced data filled in between two measured
    ones, where an OXTS packet was lost: their GPS modes (posmode, velmode, orimode) are all -1.
    On KITTI 00's drive 134 records in 9 stretches of 14-16, each exactly those whose every field
    lies on the straight line in time between the measured records either side (a gyro rate
    ramping evenly while the attitude turns at one rate: the two 0.15-2 deg apart in 0.1 s); none
    on KITTI 07's."""
    return np.all(rows[:, [COL_POSMODE, COL_VELMODE, COL_ORIMODE]] == -1, axis=1)


def read_oxts(path: Path | str) -> tuple[ImuSamples, np.ndarray, np.ndarray]:
    """All OXTS records as ImuSamples (absolute stamps), the record index of each sample, and
    which samples are dropped (bool, warned of here): those whose gyro disagrees with the attitude
    (faulty_gyro_records) and those the synced data interpolated (interpolated_records).

    Records with a stamp not after the previous one are skipped with a warning.
    """
    oxts_dir = find_oxts_dir(Path(path))
    stamps_file = oxts_dir / "timestamps.txt"
    stamps_ns, rows = read_oxts_rows(oxts_dir)
    keep = np.ones(len(rows), dtype=bool)
    last = None
    for i, stamp in enumerate(stamps_ns):
        if last is not None and stamp <= last:
            keep[i] = False
            log.warning("%s: record %d has a stamp not after the previous one; skipped", stamps_file, i)
        else:
            last = stamp
    records = np.nonzero(keep)[0]
    rows = rows[keep]
    imu = ImuSamples(
        stamps_ns=stamps_ns[keep],
        gyro_rad_s=rows[:, [COL_WX, COL_WY, COL_WZ]],
        accel_m_s2=rows[:, [COL_AX, COL_AY, COL_AZ]],
        reference_velocity_m_s=rows[:, [COL_VF, COL_VL, COL_VU]],
    )
    disagreement_deg = gyro_disagreement_deg(imu.stamps_ns, imu.gyro_rad_s, rows[:, [COL_ROLL, COL_PITCH, COL_YAW]])
    faulty = faulty_gyro_records(imu.stamps_ns, disagreement_deg)
    if faulty.any():
        log.warning(
            "%s: the gyro's rotation over %g s differs from the OXTS's own attitude by up to %.1f deg (over %g deg) in %d of %d records (%s): "
            "their samples are dropped, and those steps take their rotation from the scans",
            oxts_dir / "data", GYRO_CHECK_WINDOW_S, np.nanmax(disagreement_deg), GYRO_CHECK_MAX_DEG, int(faulty.sum()), len(faulty), _ranges(records[faulty]),
        )
    interpolated = interpolated_records(rows)
    if interpolated.any():
        log.warning(
            "%s: %d of %d records (%s) were filled in by the synced data's interpolation where an OXTS packet was lost (GPS modes -1), "
            "not measured: their samples are dropped too",
            oxts_dir / "data", int(interpolated.sum()), len(interpolated), _ranges(records[interpolated]),
        )
    return imu, records, faulty | interpolated


def attitude_rotations(roll_pitch_yaw_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R_world_imu = Rz(yaw) Ry(pitch) Rx(roll) of the OXTS's attitude (N, 3)."""
    roll, pitch, yaw = np.asarray(roll_pitch_yaw_rad, np.float64).T
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1),
    ], axis=1)


def gyro_disagreement_deg(stamps_ns: np.ndarray, gyro_rad_s: np.ndarray, roll_pitch_yaw_rad: np.ndarray, window_s: float = GYRO_CHECK_WINDOW_S) -> np.ndarray:
    """(N,) for the window that starts at each record and ends at the first record window_s or
    more later: the angle (deg) between the gyro's rotation over it (each interval at the mean of
    its two samples) and the attitude's, NaN where the stream ends first."""
    n = len(stamps_ns)
    out = np.full(n, np.nan)
    if n < 2:
        return out
    R_world_imu = attitude_rotations(roll_pitch_yaw_rad)
    # The gyro's rotation from the first record to each one: G[i] (3, 3).
    dt_s = np.diff(np.asarray(stamps_ns, np.int64)) * 1e-9  # (N - 1,)
    G = np.empty((n, 3, 3))
    G[0] = np.eye(3)
    for i, (w0, w1, dt) in enumerate(zip(gyro_rad_s[:-1], gyro_rad_s[1:], dt_s)):
        G[i + 1] = G[i] @ geometry.so3_exp(0.5 * (w0 + w1) * dt)
    ends = np.searchsorted(stamps_ns, np.asarray(stamps_ns, np.int64) + int(round(window_s * 1e9)))  # (N,) first record at or after each start + window
    inside = ends < n
    starts, ends = np.nonzero(inside)[0], ends[inside]
    gyro = np.einsum("nji,njk->nik", G[starts], G[ends])  # G_start^T G_end
    attitude = np.einsum("nji,njk->nik", R_world_imu[starts], R_world_imu[ends])
    cos = (np.einsum("nji,nji->n", attitude, gyro) - 1.0) / 2.0  # trace(attitude^T gyro)
    out[starts] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def faulty_gyro_records(stamps_ns: np.ndarray, disagreement_deg: np.ndarray) -> np.ndarray:
    """(N,) bool: the records inside a window whose gyro and attitude disagree by more than
    GYRO_CHECK_MAX_DEG, from gyro_disagreement_deg's (N,) angles."""
    ends = np.searchsorted(stamps_ns, np.asarray(stamps_ns, np.int64) + int(round(GYRO_CHECK_WINDOW_S * 1e9)))
    faulty = np.zeros(len(stamps_ns), bool)
    for start in np.nonzero(disagreement_deg > GYRO_CHECK_MAX_DEG)[0]:
        faulty[start : ends[start] + 1] = True
    return faulty


def _ranges(values: np.ndarray, most: int = 5) -> str:
    """'0-15, 1958-1970, ...' of sorted integers."""
    runs: list[list[int]] = []
    for v in values.tolist():
        if runs and v == runs[-1][1] + 1:
            runs[-1][1] = v
        else:
            runs.append([v, v])
    text = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in runs[:most])
    return text + (f" and {len(runs) - most} more stretches" if len(runs) > most else "")


def oxts_T_velo_imu(path: Path) -> np.ndarray:
    """The IMU-to-LiDAR extrinsic: calib_imu_to_velo.txt beside the OXTS folder, else KITTI's value."""
    oxts_dir = find_oxts_dir(Path(path))
    for candidate in (oxts_dir / "calib_imu_to_velo.txt", oxts_dir.parent / "calib_imu_to_velo.txt"):
        if candidate.is_file():
            return read_calib_imu_to_velo(candidate)
    log.info("%s: no calib_imu_to_velo.txt, using KITTI raw's published IMU-to-Velodyne extrinsic", oxts_dir)
    return DEFAULT_T_VELO_IMU.copy()


def attach_oxts_clock(
    imu: ImuSamples, records: np.ndarray, frame_stamps_ns: np.ndarray, first_record: int = 0, faulty: np.ndarray | None = None,
) -> ImuSamples:
    """Move OXTS stamps into a sequence's clock; record `first_record` is the sequence's frame 0.

    The 10 Hz "synced" OXTS has one record per frame by construction, while its own stamps jitter
    by a few ms against times.txt; there, record first_record + i takes frame i's stamp (records past
    the last frame keep their own spacing). Any other stream (the 100 Hz extract) is shifted by one
    clock offset. The samples `faulty` (N,) bool marks (read_oxts's) are left out once stamped.
    """
    if first_record not in set(records.tolist()):
        raise DataError("oxts", f"record {first_record} (the sequence's frame 0) is missing")
    anchor = imu.stamps_ns[int(np.nonzero(records == first_record)[0][0])]
    shifted = imu.stamps_ns - anchor + int(frame_stamps_ns[0])
    frame_period_ns = float(np.median(np.diff(frame_stamps_ns))) if len(frame_stamps_ns) > 1 else 0.0
    imu_period_ns = float(np.median(np.diff(imu.stamps_ns))) if len(imu) > 1 else 0.0
    synced = frame_period_ns > 0 and abs(imu_period_ns - frame_period_ns) < 0.2 * frame_period_ns
    if synced:
        frame_of_record = records - first_record
        in_range = (frame_of_record >= 0) & (frame_of_record < len(frame_stamps_ns))
        stamps = shifted.copy()
        stamps[in_range] = frame_stamps_ns[frame_of_record[in_range]]
        last_in = int(np.nonzero(in_range)[0][-1])
        after = np.arange(len(stamps)) > last_in
        stamps[after] = shifted[after] - shifted[last_in] + stamps[last_in]
        before = np.arange(len(stamps)) < int(np.nonzero(in_range)[0][0])
        stamps[before] = shifted[before] - shifted[~before][0] + stamps[~before][0]
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if not keep.all():
            log.warning("oxts: %d records out of order after syncing to the frame clock; skipped", int((~keep).sum()))
        shifted = stamps
    else:
        keep = np.ones(len(imu), bool)
    if faulty is not None:
        keep &= ~np.asarray(faulty, bool)
    stamped = ImuSamples(shifted, imu.gyro_rad_s, imu.accel_m_s2, imu.reference_velocity_m_s)
    return stamped if keep.all() else stamped.select(keep)
