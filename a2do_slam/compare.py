"""`a2do-slam compare`: run several methods on several sequences and report who won where.

Each (sequence, method) is one `run` into DIR/runs/<sequence>/<method>/ (in parallel processes);
then metrics.json, report.md, a self-contained report.html and PNG plots are written from those
run folders. The numbers are the runs' own metrics (the same `evaluate` as `a2do-slam evaluate`).
"""

from __future__ import annotations

import base64
import json
import logging
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from a2do_slam.config import Config, load_config
from a2do_slam.coverage import coverage
from a2do_slam.datasets.registry import reader_kind
from a2do_slam.errors import A2doError, ConfigError
from a2do_slam.report import write_json
from a2do_slam.signals import raise_on_sigterm
from a2do_slam.trajectory_io import atomic_write_text

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Method:
    name: str
    mode: str
    model: str | None = None  # the variant whose shipped checkpoint it runs
    description: str = ""


METHODS = {
    m.name: m
    for m in (
        Method("a2do-lvio", "learned", "lvio", "A2DO LiDAR-visual-inertial network alone"),
        Method("a2do-vio", "learned", "vio", "A2DO visual-inertial network alone"),
        Method("a2do-lio", "learned", "lio", "A2DO LiDAR-inertial network alone"),
        Method("a2do-lvio-fused", "learned", "lvio_fused", "A2DO LVIO weighing its LiDAR and camera priors by their sigmas, alone"),
        Method("kiss-icp", "icp", None, "KISS-ICP alone"),
        Method("imu", "imu", None, "IMU dead reckoning in the smoother"),
        Method("fused", "imu_learned_icp", None, "IMU + A2DO LVIO (VIO without a LiDAR) + KISS-ICP, cross-checked (the default run)"),
    )
}
ERROR_FILE = "error.txt"  # in a run folder: why that run did not finish
METRIC_KEYS = ("ape_rmse_m", "rpe_trans_m", "rpe_rot_deg", "t_rel_pct", "r_rel_deg_per_100m")


def model_path(variant: str, overrides: dict[str, str]) -> Path:
    from frontend.checkpoint import SHIPPED_MODEL

    path = Path(overrides[variant]) if variant in overrides else SHIPPED_MODEL.with_name(f"a2do_compact_{variant}.pt")
    if not path.is_file():
        how = "make one with `make fused`" if variant == "lvio_fused" else f"train one with configs/train_compact_{variant}.yaml"
        raise ConfigError(f"no {variant.upper()} model at {path}: pass --model {variant}=CHECKPOINT or {how}")
    return path


def method_config(base: Config, method: Method, models: dict[str, str]) -> Config:
    overrides = {"mode": method.mode}
    if method.model is not None:
        overrides["checkpoint"] = str(model_path(method.model, models))
    elif method.mode == "imu_learned_icp" and "lvio" in models:
        overrides["checkpoint"] = str(model_path("lvio", models))  # else the default run's model
    return base.model_copy(update={"run": base.run.model_copy(update=overrides)})


_interrupted = None  # in a worker: the comparison's event, set once it is interrupted


def _start_worker(event) -> None:
    """A worker process's start: the comparison's event, and SIGTERM stopping it as Ctrl-C does."""
    global _interrupted
    _interrupted = event
    raise_on_sigterm()


def _stop_if_interrupted(*_progress) -> None:
    """A worker's run stops at its next frame once the comparison is stopped (a `kill` of the
    comparison alone reaches no worker; a terminal's Ctrl-C reaches them all)."""
    if _interrupted is not None and _interrupted.is_set():
        raise KeyboardInterrupt


def _run_job(data: str, config_yaml: str, out_dir: str) -> tuple[str, str, str | None]:
    """One run in a worker process (one torch thread each, the jobs share the cores): (data,
    out_dir, why it did not finish or None); the reason is also RUN_DIR/error.txt."""
    import tempfile

    import torch

    from a2do_slam.pipeline import run

    if _interrupted is not None and _interrupted.is_set():
        return data, out_dir, "not begun: the comparison was interrupted"  # (handed to the worker before it was)
    torch.set_num_threads(1)
    error_file = Path(out_dir) / ERROR_FILE
    error_file.unlink(missing_ok=True)  # a failure of an earlier report in the same folder
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(config_yaml)
    try:
        run(data, load_config(f.name), out_dir, progress=_stop_if_interrupted)
    except KeyboardInterrupt:
        # A terminal's Ctrl-C reaches the workers as well as the comparison, which may hear it
        # later (where the signal lands on another of its threads, only when a run returns): the
        # worker says so itself, so that it begins none of the runs queued for it.
        if _interrupted is not None:
            _interrupted.set()
        raise
    except A2doError as err:
        # A method this dataset cannot run (KISS-ICP without a LiDAR): its row says so, the others go on.
        error_file.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(error_file, f"{err}\n")
        return data, out_dir, str(err)
    finally:
        os.unlink(f.name)
    return data, out_dir, None


def compare(
    datasets: list[Path], methods: list[str], out_dir: Path, base: Config | None = None, models: dict[str, str] | None = None,
    jobs: int = 2, progress: Callable[[str], None] | None = None,
) -> dict:
    """Run every method on every dataset, then write the report; returns metrics.json's content."""
    run_methods(datasets, methods, out_dir, base, models, jobs, progress)
    return write_report(out_dir, [Path(d) for d in datasets], methods)


def run_methods(
    datasets: list[Path], methods: list[str], out_dir: Path, base: Config | None = None, models: dict[str, str] | None = None,
    jobs: int = 2, progress: Callable[[str], None] | None = None,
) -> None:
    """Every method on every dataset as a run into out_dir/runs/<sequence>/<method>/."""
    from a2do_slam.config import dump_config

    base = base or Config()
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ConfigError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    names = [Path(d).name for d in datasets]
    if len(set(names)) != len(names):
        raise ConfigError(f"sequence folder names must differ: {names}")
    for d in datasets:
        reader_kind(d, base.dataset)  # a path no reader knows: one error before any run
    out_dir = Path(out_dir)
    configs = {m: method_config(base, METHODS[m], models or {}) for m in methods}
    tasks = [(str(d), dump_config(configs[m]), str(out_dir / "runs" / Path(d).name / m)) for d in datasets for m in methods]
    def finished(data: str, run_dir: str, error: str | None) -> None:
        if error is not None:
            log.warning("%s on %s did not run: %s (its row is n/a)", Path(run_dir).name, Path(data).name, error)
        if progress:
            progress(run_dir)

    if jobs <= 1:
        for task in tasks:
            finished(*_run_job(*task))
    else:
        import multiprocessing

        context = multiprocessing.get_context("spawn")
        interrupted = context.Event()
        with ProcessPoolExecutor(jobs, mp_context=context, initializer=_start_worker, initargs=(interrupted,)) as pool:
            futures = [pool.submit(_run_job, *t) for t in tasks]
            try:
                for fut in as_completed(futures):
                    finished(*fut.result())
            except KeyboardInterrupt:
                # Runs not begun are dropped; those under way stop at their next frame (or on
                # their own Ctrl-C, which a terminal sends to every process of the job), and
                # their run.log says so.
                interrupted.set()
                pool.shutdown(wait=False, cancel_futures=True)
                raise


# --- the report ------------------------------------------------------------------------------


def _conditions(dataset: Path) -> dict | None:
    from a2do_slam.simulation.provenance import read_description

    d = read_description(dataset)
    if d is None:
        return None
    return {"scenario": d["scenario"], "weather": d["weather"], "dynamic": d["dynamic"], "per_frame": d["conditions_per_frame"]}


def collect(out_dir: Path, datasets: list[Path], methods: list[str]) -> dict:
    result = {"methods": {m: METHODS[m].description for m in methods}, "sequences": {}}
    for d in datasets:
        seq = {"path": str(d), "methods": {}, "calibration": {}, "crosscheck": {}}
        cond = _conditions(d)
        if cond is not None:
            seq["condition"] = {k: cond[k] for k in ("scenario", "weather", "dynamic")}
        for m in methods:
            run_dir = out_dir / "runs" / d.name / m
            metrics = json.loads((run_dir / "metrics.json").read_text()) if (run_dir / "metrics.json").is_file() else None
            fused = metrics["sources"]["fused"] if metrics else None
            seq["methods"][m] = {k: (fused or {}).get(k) for k in METRIC_KEYS} | {"run_dir": str(run_dir)}
            if (run_dir / ERROR_FILE).is_file():
                seq["methods"][m]["error"] = (run_dir / ERROR_FILE).read_text().strip()
            for source in ("learned", "icp"):
                cov = coverage(run_dir, source)
                if cov is not None:
                    seq["calibration"][f"{m}/{source}"] = cov
            timing = json.loads((run_dir / "timing.json").read_text()) if (run_dir / "timing.json").is_file() else {}
            seq["methods"][m]["fps"] = timing.get("fps")
            for source, tally in timing.get("crosscheck", {}).items():
                seq["crosscheck"][f"{m}/{source}"] = tally
        ranked = [m for m in methods if seq["methods"][m]["ape_rmse_m"] is not None]
        seq["best_ape"] = min(ranked, key=lambda m: seq["methods"][m]["ape_rmse_m"]) if ranked else None
        result["sequences"][d.name] = seq
    return result


def _fmt(v, digits=3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _table(result: dict, methods: list[str], key: str, digits: int = 3, best_is=min) -> list[list[str]]:
    rows = [["sequence"] + methods]
    for name, seq in result["sequences"].items():
        values = [seq["methods"][m].get(key) for m in methods]
        best = best_is((v for v in values if v is not None), default=None)
        rows.append([name] + [("**" + _fmt(v, digits) + "**") if v is not None and v == best else _fmt(v, digits) for v in values])
    return rows


def _markdown(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def _html_table(rows: list[list[str]]) -> str:
    def cell(text, tag):
        bold = text.startswith("**")
        text = text.strip("*")
        return f"<{tag}>{'<b>' + text + '</b>' if bold else text}</{tag}>"

    head = "".join(cell(c, "th") for c in rows[0])
    body = "".join("<tr>" + "".join(cell(c, "td") for c in r) + "</tr>" for r in rows[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


SPEED_NOTE = "with `--jobs` above 1 the runs shared the cores"
CROSSCHECK_NOTE = (
    "How each run's cross-check took each odometry source's motions against the others and the IMU's prediction: "
    "as given, down-weighted (its covariance inflated) or dropped. No ground truth is needed."
)


def write_report(out_dir: Path, datasets: list[Path], methods: list[str], table3: dict | None = None) -> dict:
    """report.md, report.html, metrics.json and the PNGs of the runs under out_dir/runs; with
    `table3` (ablation_table's result) also the Table III analogue."""
    from a2do_slam import compare_plots

    out_dir = Path(out_dir)
    result = collect(out_dir, datasets, methods)
    plots = compare_plots.plot_all(out_dir, datasets, methods, result)
    result["plots"] = [str(p.relative_to(out_dir)) for p in plots]
    if table3 is not None:
        result["table3"] = table3
    write_json(out_dir / "metrics.json", result)
    tables = {
        "APE RMSE (m), SE(3)-aligned; best in bold": _table(result, methods, "ape_rmse_m"),
        "KITTI t_rel (%)": _table(result, methods, "t_rel_pct", 2),
        "KITTI r_rel (deg/100 m)": _table(result, methods, "r_rel_deg_per_100m", 2),
        "RPE per frame, translation (m)": _table(result, methods, "rpe_trans_m", 4),
        f"Frames per second of each run (timing.json; {SPEED_NOTE}); fastest in bold": _table(result, methods, "fps", 1, best_is=max),
    }
    severity = robustness_rows(result, methods)
    if severity is not None:
        tables["Robustness over severity: APE RMSE (m); fog as beta (1/m), the others in [0, 1]"] = severity
        tables["Robustness over severity: KITTI t_rel (%)"] = robustness_rows(result, methods, "t_rel_pct")
    if table3 is not None:
        tables["Table III analogue, the network alone: KITTI t_rel (%) / r_rel (deg/100 m); best t_rel in bold"] = table3_rows(table3)
    calib = [["sequence", "method/source", "1-sigma", "2-sigma", "median sigma (m)", "median error (m)", "rotation 1- / 2-sigma"]]
    for name, seq in result["sequences"].items():
        for key, c in seq["calibration"].items():
            rotation = f"{100 * c['rotation_coverage_1sigma']:.1f} / {100 * c['rotation_coverage_2sigma']:.1f} %" if "rotation_coverage_1sigma" in c else "n/a"
            calib.append([name, key, f"{100 * c['coverage_1sigma']:.1f} %", f"{100 * c['coverage_2sigma']:.1f} %", f"{c['median_sigma_m']:.4f}", f"{c['median_error_m']:.4f}", rotation])
    crosscheck = [["sequence", "method/source", "motions", "as given", "down-weighted", "dropped"]]
    for name, seq in result["sequences"].items():
        for key, t in seq["crosscheck"].items():
            crosscheck.append([name, key, str(t["motions"])] + [f"{100 * t[k] / max(t['motions'], 1):.1f} %" for k in ("as_given", "downweighted", "dropped")])
    md = ["# Comparison", "", "Methods: " + "; ".join(f"`{m}`: {METHODS[m].description}" for m in methods), ""]
    md += ["Best APE per sequence: " + ", ".join(f"{n}: **{s['best_ape']}**" for n, s in result["sequences"].items()), ""]
    for title, rows in tables.items():
        md += [f"## {title}", "", _markdown(rows), ""]
    failed = [(name, m, r["error"]) for name, seq in result["sequences"].items() for m, r in seq["methods"].items() if "error" in r]
    if failed:
        md += ["## Runs that did not finish", ""] + [f"- `{m}` on {name}: {error}" for name, m, error in failed] + [""]
    md += ["## Confidence calibration", "", "Share of per-axis relative-translation errors inside the predicted sigma (a calibrated Gaussian: 68 % and 95 %).", "", _markdown(calib), ""]
    md += ["## Cross-check", "", CROSSCHECK_NOTE, "", _markdown(crosscheck), ""]
    md += ["## Plots", ""] + [f"![{p.stem}]({p.relative_to(out_dir)})" for p in plots] + [""]
    atomic_write_text(out_dir / "report.md", "\n".join(md))
    html = ["<!doctype html><html><head><meta charset='utf-8'><title>a2do-slam comparison</title>",
            "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:8px 0}"
            "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}img{max-width:100%}</style></head><body>",
            "<h1>Comparison</h1>", "<p>" + "; ".join(f"<code>{m}</code>: {METHODS[m].description}" for m in methods) + "</p>"]
    for title, rows in tables.items():
        html += [f"<h2>{title}</h2>", _html_table(rows)]
    if failed:
        html += ["<h2>Runs that did not finish</h2>", "<ul>" + "".join(f"<li><code>{m}</code> on {name}: {error}</li>" for name, m, error in failed) + "</ul>"]
    html += ["<h2>Confidence calibration</h2>", _html_table(calib), "<h2>Cross-check</h2>", f"<p>{CROSSCHECK_NOTE}</p>", _html_table(crosscheck), "<h2>Plots</h2>"]
    for p in plots:
        html.append(f"<h3>{p.stem}</h3><img src='data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}'>")
    html.append("</body></html>")
    atomic_write_text(out_dir / "report.html", "\n".join(html))
    return result


# --- benchmark suites ------------------------------------------------------------------------

ABLATIONS = ("base", "tf", "sf", "full")
ABLATION_NAMES = {"base": "Base", "tf": "Base+TF", "sf": "Base+SF", "full": "full (A2DO LVIO)"}
TABLE3_CONDITIONS = ("static_clear_noon", "static_rainy_night", "dynamic_rainy_night")
KITTI_TEST_SEQUENCES = ("05", "07", "10")


SIMULATED_SUITES = {"carla-loc-like": "heldout", "robustness": "robustness"}


def suite_datasets(
    suite: str, frames: int, data_root: Path, seed: int = 900, progress: Callable[[str], None] | None = None, camera_scale: float | None = None,
) -> list[Path]:
    """The datasets of a suite: `carla-loc-like` renders (or reuses) the held-out town in all six
    conditions under data_root, `robustness` the held-out town under one degradation at a time at
    three severities; `kitti` takes sequences 05, 07, 10 of a KITTI odometry root. A drive is
    reused where this simulator rendered it with these frames and seed (and camera_scale, where
    given; a new render takes 1.0 if not)."""
    if suite in SIMULATED_SUITES:
        from a2do_slam.simulation.provenance import render_mismatch
        from a2do_slam.simulation.scenarios import SCENARIOS, SUITES
        from a2do_slam.simulation.writer import simulate

        out = []
        for k, name in enumerate(SUITES[SIMULATED_SUITES[suite]]):
            path = Path(data_root) / name
            reason = render_mismatch(path, frames, seed + k, camera_scale, lidar_sensor="hdl64e")
            if reason is not None:
                if progress:
                    progress(f"simulate {name}" + ("" if reason.startswith("not rendered") else f" ({reason})"))
                simulate(SCENARIOS[name], frames, seed + k, path, camera_scale=1.0 if camera_scale is None else camera_scale)
            out.append(path)
        return out
    if suite == "kitti":
        paths = [Path(data_root) / "sequences" / s for s in KITTI_TEST_SEQUENCES]
        missing = [str(p) for p in paths if not p.is_dir()]
        if missing:
            raise ConfigError(f"suite kitti: missing {', '.join(missing)} (pass the KITTI odometry root with --data)")
        return paths
    raise ConfigError(f"unknown suite '{suite}'; known: {', '.join(SIMULATED_SUITES)}, kitti")


def robustness_rows(result: dict, methods: list[str], key: str = "ape_rmse_m") -> list[list[str]] | None:
    """The severity table: a row per degradation and severity (the clear drive first), a column
    per method; None when no sequence of the severity suite is in the result."""
    from a2do_slam.simulation.scenarios import severity_of

    found = []
    for name, seq in result["sequences"].items():
        sev = severity_of(seq.get("condition", {}).get("scenario", ""))
        if sev is not None:
            found.append((sev, seq))
    if not any(kind != "clear" for (kind, _), _ in found):
        return None
    rows = [["degradation", "severity"] + methods]
    for (kind, level), seq in sorted(found, key=lambda x: (x[0][0] != "clear", x[0][0], x[0][1])):
        values = [seq["methods"][m][key] for m in methods]
        best = min((v for v in values if v is not None), default=None)
        rows.append([kind, f"{level:g}"] + [("**" + _fmt(v) + "**") if v is not None and v == best else _fmt(v) for v in values])
    return rows


def table3_rows(table3: dict) -> list[list[str]]:
    """Rows of ablation x condition, "t_rel / r_rel", the best t_rel of each condition in bold;
    an ablation without a model says so."""
    present = sorted({c for row in table3.values() for c in row if c != "missing"})
    conditions = [c for suffix in TABLE3_CONDITIONS for c in present if c.endswith(suffix)]
    best = {c: min((row[c]["t_rel_pct"] for row in table3.values() if c in row), default=None) for c in conditions}
    rows = [["model"] + conditions]
    for ablation in ABLATIONS:
        row = table3.get(ablation, {})
        if "missing" in row or not row:
            rows.append([ABLATION_NAMES[ablation]] + ["not trained"] * len(conditions))
            continue
        cells = []
        for c in conditions:
            m = row.get(c)
            text = "-" if m is None else f"{m['t_rel_pct']:.2f} / {m['r_rel_deg_per_100m']:.2f}"
            cells.append(f"**{text}**" if m is not None and m["t_rel_pct"] == best[c] else text)
        rows.append([ABLATION_NAMES[ablation]] + cells)
    return rows


def ablation_table(out_dir: Path, datasets: list[Path], base: Config, ablations: tuple[str, ...] = ABLATIONS) -> dict:
    """The paper's Table III: t_rel / r_rel of Base, Base+TF, Base+SF and the full LVIO alone, on
    the three conditions it names, one run after another; an ablation without a trained model is
    reported missing. The full model's row reuses the a2do-lvio runs of the same report where they
    exist (the same model, the same settings)."""
    from a2do_slam.config import dump_config
    from frontend.checkpoint import SHIPPED_MODEL

    table = {}
    chosen = [d for d in datasets if any(d.name.endswith(c) for c in TABLE3_CONDITIONS)]
    tasks = []
    for ablation in ablations:
        ckpt = SHIPPED_MODEL if ablation == "full" else SHIPPED_MODEL.with_name(f"a2do_compact_lvio_{ablation}.pt")
        if not ckpt.is_file():
            table[ablation] = {"missing": f"no model at {ckpt.name}: train it with training.ablation={ablation}"}
            continue
        config = base.model_copy(update={"run": base.run.model_copy(update={"mode": "learned", "checkpoint": str(ckpt)})})
        table[ablation] = {}
        for d in chosen:
            lvio_run = out_dir / "runs" / d.name / "a2do-lvio"
            if ablation == "full" and (lvio_run / "metrics.json").is_file() and load_config(lvio_run / "config.yaml").run == config.run:
                table[ablation][d.name] = _table3_entry(lvio_run)
                continue
            tasks.append((ablation, d, str(d), dump_config(config), str(out_dir / "ablation" / d.name / ablation)))
    for ablation, d, *task in tasks:
        error = _run_job(*task)[2]
        if error is not None:
            raise A2doError(f"the {ablation} ablation on {d.name}: {error}")
        table[ablation][d.name] = _table3_entry(Path(task[2]))
    return table


def _table3_entry(run_dir: Path) -> dict:
    m = json.loads((run_dir / "metrics.json").read_text())["sources"]["fused"]
    return {"t_rel_pct": m["t_rel_pct"], "r_rel_deg_per_100m": m["r_rel_deg_per_100m"], "ape_rmse_m": m["ape_rmse_m"]}
