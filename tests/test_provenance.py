"""Which simulator rendered a drive: the digest in scenario.json, the warning for a drive another
simulator rendered, and `simulate --suite` rendering such a drive again instead of keeping it."""

import json
import logging
import shutil
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from a2do_slam.cli import app
from a2do_slam.config import DatasetConfig
from a2do_slam.datasets import open_sequence
from a2do_slam.errors import DataError
from a2do_slam.info import format_summary, summarize_sequence
from a2do_slam.simulation.provenance import PACKAGE_ROOT, render_mismatch, render_source_files, simulator_digest
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate

# Imported on the way to the writer, but deciding nothing of a render's bytes.
NOT_RENDER_MODULES = {"a2do_slam", "a2do_slam.config", "a2do_slam.errors", "a2do_slam.datasets", "a2do_slam.datasets.registry"}


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return simulate(SCENARIOS["Town05_static_foggy_noon"], 3, 11, tmp_path_factory.mktemp("prov") / "drive", workers=1, camera_scale=0.25)


def test_digest_covers_every_module_the_writer_imports():
    code = "import sys, a2do_slam.simulation.writer; print(' '.join(m for m in sys.modules if m.startswith('a2do_slam')))"
    imported = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
    covered = {".".join(("a2do_slam", *f.relative_to(PACKAGE_ROOT).with_suffix("").parts)) for f in render_source_files()}
    covered = {m.removesuffix(".__init__") for m in covered}
    assert "a2do_slam.simulation.writer" in covered and "a2do_slam.simulation.provenance" not in covered
    assert imported - NOT_RENDER_MODULES - {"a2do_slam.simulation.provenance"} <= covered, "add these to RENDER_SOURCES"


def test_scenario_names_its_simulator(drive):
    description = json.loads((drive / "scenario.json").read_text())
    assert description["simulator_digest"] == simulator_digest() and len(simulator_digest()) == 16
    assert description["camera_scale"] == 0.25
    assert render_mismatch(drive, frames=3, seed=11, camera_scale=0.25, camera=True) is None
    assert "seed 11, not 12" in render_mismatch(drive, frames=3, seed=12)
    assert "frames 3, not 600" in render_mismatch(drive, frames=600)
    assert "camera_scale 0.25, not 0.5" in render_mismatch(drive, camera_scale=0.5)
    assert render_mismatch(drive, camera=False) == "rendered with a camera"
    assert render_mismatch(drive.parent / "nothing") == "not rendered (no scenario.json)"
    seq = open_sequence(drive, DatasetConfig())
    assert seq.provenance["current_simulator"] is True and seq.provenance["seed"] == 11
    summary = format_summary(summarize_sequence(seq))
    assert f"seed 11, rendered by this simulator (digest {simulator_digest()})" in summary
    # The simulated IMU's samples read its calibration's noise (within a factor of two: no hint).
    assert "imu white noise (gyro rad/s/sqrt(Hz) / accelerometer m/s^2/sqrt(Hz)): calibration 0.001 / 0.01; second differences over the frames" in summary
    assert "more than twice" not in summary


def _stale_copy(drive, to, digest):
    shutil.copytree(drive, to)
    description = json.loads((to / "scenario.json").read_text())
    if digest is None:
        del description["simulator_digest"]
    else:
        description["simulator_digest"] = digest
    (to / "scenario.json").write_text(json.dumps(description))
    return to


def test_a_drive_from_another_simulator_is_told_apart(drive, tmp_path, caplog):
    stale = _stale_copy(drive, tmp_path / "stale", "0123456789abcdef")
    assert "another simulator (digest 0123456789abcdef" in render_mismatch(stale)
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(stale, DatasetConfig())
    assert seq.provenance["current_simulator"] is False
    assert "rendered by another simulator (digest 0123456789abcdef)" in format_summary(summarize_sequence(seq))
    assert any(str(stale) in r.getMessage() and "another simulator" in r.getMessage() for r in caplog.records)
    older = _stale_copy(drive, tmp_path / "older", None)
    assert "earlier simulator" in render_mismatch(older)
    assert "rendered by an earlier simulator (no digest)" in format_summary(summarize_sequence(open_sequence(older, DatasetConfig())))


def test_suite_renders_a_stale_drive_again(tmp_path):
    out = tmp_path / "suite"
    args = ["simulate", "--suite", "dense-fog", "--frames", "2", "--seed", "5", "--no-camera", "--workers", "1", "--out", str(out)]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == 3
    stale = out / names[1]
    description = json.loads((stale / "scenario.json").read_text())
    description["simulator_digest"] = "0123456789abcdef"
    (stale / "scenario.json").write_text(json.dumps(description))
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0, again.output
    assert again.output.count("exists, kept") == 2
    assert f"{stale}: rendered by another simulator" in again.output
    assert render_mismatch(stale, frames=2, seed=6) is None  # rendered again, by this simulator
    other_seed = CliRunner().invoke(app, args[:6] + ["6"] + args[7:])
    assert other_seed.output.count("rendering it again") == 3


def test_a_broken_scenario_file_is_named(drive, tmp_path):
    broken = _stale_copy(drive, tmp_path / "broken", None)
    (broken / "scenario.json").write_text('{"scenario": ')
    with pytest.raises(DataError, match=r"scenario\.json: not a scenario description"):
        open_sequence(broken, DatasetConfig())
