"""A training folder read back (history.json, train.log, config.yaml; no torch needed): how far
the training got, how it ended, its epochs' figures; what `a2do-slam info` prints for it and what
the training plot draws."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from a2do_slam.errors import DataError
from a2do_slam.logfile import last_message

HISTORY = "history.json"
TRAIN_LOG = "train.log"  # written by frontend.train (rank 0)
TRAINING_PLOT = "training.png"


def is_training_folder(path: Path) -> bool:
    """A folder `train` wrote into: its train.log, or (a training from before the log) its
    history.json beside last.pt."""
    path = Path(path)
    return path.is_dir() and ((path / TRAIN_LOG).is_file() or ((path / HISTORY).is_file() and (path / "last.pt").is_file()))


def summarize_training(train_dir: Path) -> dict:
    """{"folder", "epochs_done", "epochs" (planned; None without config.yaml), "state"
    ("finished", "stopped", "unfinished": killed, or still going; "no log": a training from
    before train.log), "last_line", "best_epoch"
    (from 1; None before one was taken), "history"}."""
    train_dir = Path(train_dir)
    history_path = train_dir / HISTORY
    try:
        history = json.loads(history_path.read_text()) if history_path.is_file() else []
    except json.JSONDecodeError as err:
        raise DataError(history_path, f"not JSON ({err})") from err
    config_path = train_dir / "config.yaml"
    planned = None
    if config_path.is_file():
        try:
            planned = (yaml.safe_load(config_path.read_text()) or {}).get("training", {}).get("epochs")
        except yaml.YAMLError as err:
            raise DataError(config_path, f"not YAML ({err})") from err
    line = last_message(train_dir / TRAIN_LOG) or ""
    state = "finished" if line.startswith("training finished") else "stopped" if line.startswith("training stopped") else "unfinished"
    if not (train_dir / TRAIN_LOG).is_file():
        state = "no log"
    selected = [h["epoch"] for h in history if h.get("selected")]
    return {
        "folder": str(train_dir), "epochs_done": len(history), "epochs": planned, "state": state, "last_line": line,
        "best_epoch": selected[-1] + 1 if selected else None, "history": history,
    }


def format_training_summary(summary: dict) -> str:
    planned = f"/{summary['epochs']}" if summary["epochs"] is not None else ""
    ending = {
        "finished": "finished", "stopped": summary["last_line"], "unfinished": f"not finished (killed, or under way); train.log ends: {summary['last_line'] or '(empty)'}",
        "no log": "how it ended is not known (no train.log: it predates them)",
    }
    lines = [f"{summary['folder']}: a training, {summary['epochs_done']}{planned} epochs in history.json; {ending[summary['state']]}"]
    if summary["history"]:
        lines.append("epoch  phase    tau    train global_t  val global_t (m^2)  val 1/2-sigma  keep LiDAR / camera / IMU")
        for h in summary["history"]:
            best = "  <- best.pt" if summary["best_epoch"] == h["epoch"] + 1 else ""
            phase = "warm-up" if h.get("warmup") else "joint"
            lines.append(
                f"{h['epoch'] + 1:5d}  {phase:7s} {h['tau']:5.3f}  {h['global_t']:14.4g}  {h['val_global_t']:18.4g}  "
                f"{h['coverage_1sigma']:5.2f} / {h['coverage_2sigma']:4.2f}  {h['keep_lidar']:.2f} / {h['keep_visual']:.2f} / {h['keep_imu']:.2f}{best}"
            )
    plot = Path(summary["folder"]) / TRAINING_PLOT
    if plot.is_file():
        lines.append(f"plot: {plot}")
    return "\n".join(lines)
