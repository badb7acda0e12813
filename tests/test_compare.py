"""`compare`: every file, table and plot of a report, and its numbers equal `evaluate`'s."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from a2do_slam.compare import compare
from a2do_slam.config import load_config
from a2do_slam.errors import ConfigError
from a2do_slam.metrics import evaluate
from a2do_slam.simulation.scenarios import SCENARIOS
from a2do_slam.simulation.writer import simulate
from a2do_slam.trajectory_io import read_trajectory

METHODS = ["kiss-icp", "a2do-lvio", "fused"]


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("drives")
    return [
        simulate(SCENARIOS["Town05_static_clear_noon"], 25, 1, root / "clear", workers=1, camera_scale=0.3),
        simulate(SCENARIOS["Town05_dynamic_rainy_night"], 25, 2, root / "rain", workers=1, camera_scale=0.3),
    ]


@pytest.fixture(scope="module")
def report(drives, untrained_checkpoint, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("compare") / "report"
    base = load_config(None, ["run.record_mcap=false"])
    result = compare(drives, METHODS, out, base, {"lvio": str(untrained_checkpoint)}, jobs=2)
    return out, result


def test_report_files_tables_and_plots(report, drives):
    out, result = report
    for name in ("report.md", "report.html", "metrics.json", "ape_by_condition.png"):
        assert (out / name).is_file(), name
    for d in drives:
        for prefix in ("trajectories", "errors", "decisions"):
            path = out / f"{prefix}_{d.name}.png"
            assert path.is_file() and path.stat().st_size > 10_000, path
    md = (out / "report.md").read_text()
    for title in ("APE RMSE", "t_rel", "r_rel", "Confidence calibration"):
        assert title in md
    assert all(m in md for m in METHODS) and "clear" in md and "rain" in md
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(result["plots"])
    saved = json.loads((out / "metrics.json").read_text())
    assert set(saved["sequences"]) == {"clear", "rain"}
    assert saved["sequences"]["rain"]["condition"]["weather"] == "rainy_night"
    assert "fused/learned" in saved["sequences"]["clear"]["calibration"]
    # The cross-check's tally of each run, as the run wrote it.
    for name in ("clear", "rain"):
        timing = json.loads((out / "runs" / name / "fused" / "timing.json").read_text())
        assert {k: v for k, v in saved["sequences"][name]["crosscheck"].items() if k.startswith("fused/")} == {f"fused/{s}": t for s, t in timing["crosscheck"].items()}
    assert "## Cross-check" in md and "| clear | fused/learned |" in md and "<h2>Cross-check</h2>" in html
    assert saved["sequences"]["clear"]["best_ape"] in METHODS
    # Each run's frame rate, as its timing.json has it, the fastest in bold.
    fps = {m: json.loads((out / "runs" / "clear" / m / "timing.json").read_text())["fps"] for m in METHODS}
    assert {m: saved["sequences"]["clear"]["methods"][m]["fps"] for m in METHODS} == fps
    row = next(line for line in md.split("## Frames per second")[1].splitlines() if line.startswith("| clear |"))
    assert row == "| clear | " + " | ".join(f"**{v:.1f}**" if v == max(fps.values()) else f"{v:.1f}" for v in fps.values()) + " |"


def test_report_numbers_equal_evaluate(report, drives):
    out, result = report
    for d in drives:
        for m in METHODS:
            run_dir = out / "runs" / d.name / m
            ref = read_trajectory(run_dir / "ground_truth.tum.txt", "tum")
            expected = evaluate(ref, read_trajectory(run_dir / "trajectory.tum.txt", "tum"))
            got = result["sequences"][d.name]["methods"][m]
            for key in ("ape_rmse_m", "rpe_trans_m"):
                assert got[key] == pytest.approx(expected[key], rel=1e-6), (d.name, m, key)
            # The file's quaternions have nine decimals: each pose's rotation is off by up to
            # 2e-9 rad, a relative rotation's by 4e-9 rad (2.3e-7 deg), more than 1e-6 of an
            # RPE of a few hundredths of a degree.
            assert got["rpe_rot_deg"] == pytest.approx(expected["rpe_rot_deg"], rel=1e-6, abs=2.3e-7), (d.name, m)
    # A geometric method on clean simulated drives beats an untrained network.
    assert result["sequences"]["clear"]["methods"]["kiss-icp"]["ape_rmse_m"] < result["sequences"]["clear"]["methods"]["a2do-lvio"]["ape_rmse_m"]


def test_a_report_rewritten_for_fewer_sequences_removes_the_plots_it_no_longer_writes(report, drives, tmp_path, caplog):
    """The same folder reported again for the clear drive alone: the rain drive's plots go (they
    read as this report's), the clear drive's are rewritten, a file of the user's stays."""
    import shutil

    from a2do_slam.compare import write_report

    out = tmp_path / "report"
    shutil.copytree(report[0], out)
    (out / "notes.png").write_bytes(b"the user's")
    with caplog.at_level("INFO", logger="a2do_slam.compare_plots"):
        result = write_report(out, drives[:1], METHODS)
    left = sorted(p.name for p in out.glob("*.png"))
    assert left == sorted(["ape_by_condition.png", "notes.png"] + [f"{k}_clear.png" for k in ("trajectories", "errors", "decisions")])
    assert sorted(Path(p).name for p in result["plots"]) == sorted(n for n in left if n != "notes.png")
    assert "decisions_rain.png, errors_rain.png, trajectories_rain.png" in caplog.text


def test_unknown_method_and_missing_model_are_clear_errors(drives, tmp_path):
    with pytest.raises(ConfigError, match="unknown method"):
        compare(drives, ["orb-slam"], tmp_path / "x")
    with pytest.raises(ConfigError, match="no VIO model"):
        compare(drives, ["a2do-vio"], tmp_path / "y", models={"vio": str(tmp_path / "missing.pt")})
    done = subprocess.run([sys.executable, "-m", "a2do_slam.cli", "compare", str(drives[0]), "--out", str(tmp_path / "z"), "--methods", "bogus"], capture_output=True, text=True)
    assert done.returncode != 0 and "unknown method" in done.stderr and "Traceback" not in done.stderr


def test_robustness_table_orders_severities_under_the_clear_drive(report):
    """The severity table: the clear drive first, then each degradation by severity, best in
    bold; a report without any severity drive (the two drives here) has none."""
    from a2do_slam.compare import robustness_rows
    from a2do_slam.simulation.scenarios import SUITES

    out, result = report
    assert robustness_rows(result, METHODS) is None
    assert "Robustness over severity" not in (out / "report.md").read_text()
    names = SUITES["robustness"]
    fake = {"sequences": {n: {"condition": {"scenario": n}, "methods": {"a": {"ape_rmse_m": 1.0 + i}, "b": {"ape_rmse_m": 2.0}}} for i, n in enumerate(reversed(names))}}
    rows = robustness_rows(fake, ["a", "b"])
    assert rows[0] == ["degradation", "severity", "a", "b"] and len(rows) == 1 + len(names)
    assert rows[1][:2] == ["clear", "0"]
    assert [r[:2] for r in rows[2:5]] == [["fog", "0.01"], ["fog", "0.03"], ["fog", "0.06"]]
    assert rows[1][2:] == [f"{len(names):.3f}", "**2.000**"]  # clear is last in the fake: a = 13
    a = fake["sequences"]["Town05_static_rain_s3"]["methods"]["a"]["ape_rmse_m"]
    assert rows[-1][:2] == ["rain", "1"] and rows[-1][2:] == [f"{a:.3f}", "**2.000**"]


def test_table3_in_the_report_with_the_best_in_bold_and_the_untrained_named(report, drives, tmp_path, monkeypatch):
    """Table III: one row per ablation in the paper's order, a column per condition, t_rel / r_rel
    with the best t_rel of each condition in bold; an ablation without a model reads "not
    trained"; the full model's row reuses this report's a2do-lvio runs when the settings match."""
    import shutil

    import a2do_slam.compare as compare_module
    from a2do_slam.compare import ablation_table, table3_rows, write_report

    out, _ = report
    table3 = {
        "base": {"Town05_dynamic_rainy_night": {"t_rel_pct": 3.0, "r_rel_deg_per_100m": 0.5}, "Town05_static_clear_noon": {"t_rel_pct": 1.0, "r_rel_deg_per_100m": 0.25}},
        "tf": {"missing": "no model"},
        "sf": {"Town05_dynamic_rainy_night": {"t_rel_pct": 2.0, "r_rel_deg_per_100m": 0.75}, "Town05_static_clear_noon": {"t_rel_pct": 4.0, "r_rel_deg_per_100m": 1.0}},
        "full": {"Town05_dynamic_rainy_night": {"t_rel_pct": 2.5, "r_rel_deg_per_100m": 0.5}, "Town05_static_clear_noon": {"t_rel_pct": 1.5, "r_rel_deg_per_100m": 0.5}},
    }
    rows = table3_rows(table3)
    assert rows[0] == ["model", "Town05_static_clear_noon", "Town05_dynamic_rainy_night"]
    assert [r[0] for r in rows[1:]] == ["Base", "Base+TF", "Base+SF", "full (A2DO LVIO)"]
    assert rows[1][1:] == ["**1.00 / 0.25**", "3.00 / 0.50"]
    assert rows[2][1:] == ["not trained", "not trained"]
    assert rows[3][1:] == ["4.00 / 1.00", "**2.00 / 0.75**"]
    copy = tmp_path / "report"
    shutil.copytree(out / "runs", copy / "runs")
    write_report(copy, drives, METHODS, table3)
    md = (copy / "report.md").read_text()
    assert "Table III analogue" in md and "| Base+TF | not trained | not trained |" in md
    assert json.loads((copy / "metrics.json").read_text())["table3"] == table3
    assert "Table III" not in (out / "report.md").read_text()
    # The full row from the a2do-lvio runs when their settings are the full model's: no new run.
    from a2do_slam.config import dump_config
    from frontend.checkpoint import SHIPPED_MODEL

    (copy / "runs" / "clear").rename(copy / "runs" / "static_clear_noon")  # a Table III condition's name
    lvio_run = copy / "runs" / "static_clear_noon" / "a2do-lvio"
    config = load_config(lvio_run / "config.yaml")
    config = config.model_copy(update={"run": config.run.model_copy(update={"checkpoint": str(SHIPPED_MODEL)})})
    (lvio_run / "config.yaml").write_text(dump_config(config))
    monkeypatch.setattr(compare_module, "_run_job", lambda *a: pytest.fail(f"ran {a[2]}"))
    got = ablation_table(copy, [drives[0].with_name("static_clear_noon")], load_config(None, ["run.record_mcap=false"]), ("full",))
    lvio = json.loads((lvio_run / "metrics.json").read_text())["sources"]["fused"]
    assert got == {"full": {"static_clear_noon": {k: lvio[k] for k in ("t_rel_pct", "r_rel_deg_per_100m", "ape_rmse_m")}}}


def test_the_decisions_plot_shows_the_lidars_share_where_the_model_fuses(tmp_path, monkeypatch):
    """A run whose learned steps report lidar_weight (the fused LVIO) gets a line of the LiDAR's
    forward share beside the keep probabilities; one without gets none."""
    import a2do_slam.compare_plots as compare_plots

    figures = []
    monkeypatch.setattr(compare_plots, "save_figure", lambda fig, path, dpi=100: figures.append(fig) or path)
    dataset = tmp_path / "drive"
    dataset.mkdir()
    for fused in (True, False):
        run_dir = tmp_path / str(fused) / "runs" / "drive" / "fused"
        run_dir.mkdir(parents=True)
        rows = []
        for i in range(5):
            learned = {"keep_prob": {"lidar": 0.9, "visual": 1.0, "imu": 0.8}, "keep": {"lidar": True, "visual": True, "imu": True}}
            if fused:
                learned["lidar_weight"] = [0.9 - 0.1 * i, 1.0, 1.0]
            rows.append({"stamp_ns": i * 100_000_000, "learned": learned, "crosscheck": {"dropped": [], "downweighted": []}})
        (run_dir / "diagnostics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        compare_plots.plot_decisions(tmp_path / str(fused), dataset, ["fused"])
    with_share, without = ([line for line in fig.axes[1].get_lines() if line.get_label().startswith("LiDAR share")] for fig in figures)
    assert len(with_share) == 1 and not without
    assert list(with_share[0].get_ydata()) == pytest.approx([0.9, 0.8, 0.7, 0.6, 0.5])


def test_the_decisions_plot_shows_each_frames_own_conditions_when_frames_were_skipped(tmp_path, monkeypatch):
    """A frame the run skipped has no diagnostics row: the conditions are those of each row's
    frame number, not of its place among the rows."""
    import a2do_slam.compare_plots as compare_plots

    figures = []
    monkeypatch.setattr(compare_plots, "save_figure", lambda fig, path, dpi=100: figures.append(fig) or path)
    dataset = tmp_path / "drive"
    dataset.mkdir()
    fog = [0.0, 0.01, 0.02, 0.03, 0.04]
    (dataset / "scenario.json").write_text(json.dumps({"conditions_per_frame": [{"fog_beta_per_m": b} for b in fog]}))
    run_dir = tmp_path / "runs" / "drive" / "fused"
    run_dir.mkdir(parents=True)
    learned = {"keep_prob": {"lidar": 1.0, "visual": 1.0, "imu": 1.0}, "keep": {"lidar": True, "visual": True, "imu": True}}
    rows = [{"index": i, "stamp_ns": i * 100_000_000, "learned": learned, "crosscheck": {"dropped": [], "downweighted": []}} for i in (0, 1, 3, 4)]
    (run_dir / "diagnostics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    compare_plots.plot_decisions(tmp_path, dataset, ["fused"])
    (line,) = [line for line in figures[0].axes[0].get_lines() if line.get_label().startswith("fog")]
    assert list(line.get_xdata()) == pytest.approx([0.0, 0.1, 0.3, 0.4])
    assert list(line.get_ydata()) == pytest.approx([20 * fog[i] for i in (0, 1, 3, 4)])


def test_the_fused_method_is_the_default_runs_model_unless_an_lvio_is_named(tmp_path, euroc_micro):
    """Without --model the fused method leaves the model to the run (the shipped LVIO, the VIO
    without a LiDAR); --model lvio=CKPT names the one it runs, as for a2do-lvio."""
    from a2do_slam.compare import METHODS as ALL, method_config
    from a2do_slam.config import Config
    from a2do_slam.datasets import open_sequence
    from a2do_slam.pipeline import checkpoint_path
    from frontend.checkpoint import SHIPPED_MODEL, SHIPPED_VIO_MODEL

    fused = method_config(Config(), ALL["fused"], {})
    assert fused.run.checkpoint is None and fused.run.mode == "imu_learned_icp"
    assert checkpoint_path(fused, open_sequence(euroc_micro)) == SHIPPED_VIO_MODEL
    assert checkpoint_path(fused) == SHIPPED_MODEL
    named = tmp_path / "lvio.pt"
    named.write_bytes(SHIPPED_MODEL.read_bytes())
    assert method_config(Config(), ALL["fused"], {"lvio": str(named)}).run.checkpoint == str(named)
    assert method_config(Config(), ALL["a2do-lvio"], {}).run.checkpoint == str(SHIPPED_MODEL)


def test_a_method_a_dataset_cannot_run_is_reported_and_the_others_go_on(tmp_path, euroc_micro, caplog):
    """KISS-ICP on the EuRoC snippet (no LiDAR): its row is n/a, the report says why, the VIO's
    run on the same dataset is there; a later report in the same folder forgets the failure once
    the run succeeds."""
    import logging

    gt = f"dataset.gt_file={euroc_micro / 'evo_trajectories' / 'V101_gt.txt'}"
    base = load_config(None, [gt, "dataset.max_frames=5", "run.record_mcap=false", "run.write_map=false"])
    with caplog.at_level(logging.WARNING):
        result = compare([euroc_micro], ["a2do-vio", "kiss-icp"], tmp_path, base, jobs=1)
    row = result["sequences"]["euroc_v101_micro"]["methods"]
    assert row["kiss-icp"]["ape_rmse_m"] is None and "mode icp needs a LiDAR" in row["kiss-icp"]["error"]
    assert row["a2do-vio"]["ape_rmse_m"] is not None and "error" not in row["a2do-vio"]
    assert "kiss-icp on euroc_v101_micro did not run: mode icp needs a LiDAR" in caplog.text
    assert [p.name for p in (tmp_path / "runs" / "euroc_v101_micro" / "kiss-icp").iterdir()] == ["error.txt"]  # found before it wrote anything
    md = (tmp_path / "report.md").read_text()
    assert "## Runs that did not finish" in md and "- `kiss-icp` on euroc_v101_micro: mode icp needs a LiDAR" in md
    assert "Runs that did not finish" in (tmp_path / "report.html").read_text()
    # The same folder, the failing method now the VIO again under that name's run folder: no stale error.
    (tmp_path / "runs" / "euroc_v101_micro" / "a2do-vio" / "error.txt").write_text("an earlier failure\n")
    again = compare([euroc_micro], ["a2do-vio"], tmp_path, base, jobs=1)
    assert "error" not in again["sequences"]["euroc_v101_micro"]["methods"]["a2do-vio"]


def test_a_report_where_no_run_finished_is_still_written(tmp_path, euroc_micro):
    """KISS-ICP alone on the EuRoC snippet: every row n/a, the report and its bar chart written
    (the chart's log axis had nothing to span: a matplotlib error lost the report)."""
    base = load_config(None, ["dataset.max_frames=5", "run.record_mcap=false", "run.write_map=false"])
    result = compare([euroc_micro], ["kiss-icp"], tmp_path, base, jobs=1)
    assert result["sequences"]["euroc_v101_micro"]["methods"]["kiss-icp"]["ape_rmse_m"] is None
    assert (tmp_path / "ape_by_condition.png").stat().st_size > 0
    assert "- `kiss-icp` on euroc_v101_micro: mode icp needs a LiDAR" in (tmp_path / "report.md").read_text()


def test_a_path_no_reader_knows_is_one_line_before_any_run(tmp_path, euroc_micro):
    from tests.test_bad_input import assert_one_line_error, run_cli

    (tmp_path / "drives" / "a").mkdir(parents=True)  # a folder of drives, not a drive
    result = run_cli("compare", euroc_micro, tmp_path / "drives", "--methods", "fused", "--out", tmp_path / "report")
    assert_one_line_error(result, "drives: no reader recognises this layout")
    assert not (tmp_path / "report").exists()


def test_a_worker_whose_run_a_ctrl_c_stopped_begins_no_other(tmp_path, monkeypatch):
    # The comparison may hear a Ctrl-C only when a run returns (where the signal lands on another
    # of its threads): the worker that heard it sets the comparison's event itself.
    import threading

    from a2do_slam import compare as compare_module
    from a2do_slam import pipeline
    from a2do_slam.config import dump_config

    event = threading.Event()
    monkeypatch.setattr(compare_module, "_interrupted", event)

    def interrupted_run(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run", interrupted_run)
    with pytest.raises(KeyboardInterrupt):
        compare_module._run_job("drive", dump_config(load_config(None)), str(tmp_path / "first"))
    assert event.is_set()
    # The next run queued for this worker is not begun.
    assert compare_module._run_job("drive", dump_config(load_config(None)), str(tmp_path / "second"))[2] == "not begun: the comparison was interrupted"
