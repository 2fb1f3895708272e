"""A study's scored trials on disk: ``DIR/trials/NNNN/metrics.json``, written by
:mod:`.run` when a trial is told, read by it and by :mod:`.report`."""
from __future__ import annotations

import json
from pathlib import Path

from flightmath import atomic_file


def trial_folder(out: Path, number: int) -> Path:
    return Path(out) / "trials" / f"{number:04d}"


def write_metrics(out: Path, metrics: dict) -> None:
    atomic_file.write_text(trial_folder(out, metrics["trial"]) / "metrics.json",
                           json.dumps(metrics, indent=1) + "\n")


def trial_metrics(out: Path) -> list[dict]:
    """Every scored trial's metrics, by trial number."""
    return [json.loads(p.read_text()) for p in sorted((Path(out) / "trials").glob("*/metrics.json"))]
