"""The run directory: resolved config, progress rows, the curve and the summary."""

from __future__ import annotations

import csv
import io
import json
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

from a2cper_dist.config import Config
from a2cper_dist.persist.serialization import write_atomic

PROGRESS_FIELDS = [
    "env_steps", "updates", "wall_seconds", "eval_return_mean", "eval_return_std", "train_return_mean",
    "env_steps_per_second", "updates_per_second", "policy_lag", "eval_length_mean", "episodes", "eval_stopped",
]
"""``eval_stopped``: 1 when the evaluation stopped once its mean could no longer reach the threshold; its
``eval_*`` values then count the episodes cut there with their returns so far (a lower bound)."""
PACKAGES = ["a2cper_dist", "ray", "torch", "gymnasium", "numpy", "msgpack", "prometheus-client", "pyyaml"]


def versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def atomic_write(path: Path, text: str) -> None:
    write_atomic(path, text.encode())


def _csv_text(fields: list[str], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


class RunDir:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict[str, Any]] = []

    def write_config(self, cfg: Config, extra: dict[str, Any]) -> None:
        doc = {**cfg.to_dict(), "versions": versions(), **extra}
        atomic_write(self.path / "config.yaml", yaml.safe_dump(doc, sort_keys=False))

    def append_progress(self, row: dict[str, Any]) -> None:
        self.rows.append(row)  # kept in memory even when the disk refuses the line
        path = self.path / "progress.csv"
        new = not path.exists()
        fields = PROGRESS_FIELDS if new else self._header(path)  # a resumed run keeps its file's columns
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            if new:
                writer.writeheader()
            writer.writerow({k: row.get(k, "") for k in fields})

    @staticmethod
    def _header(path: Path) -> list[str]:
        with open(path, newline="") as f:
            return next(csv.reader(f), None) or PROGRESS_FIELDS

    def load_progress(self, upto_env_steps: int | None = None) -> Path | None:
        """Reads an existing progress.csv back (a resumed run continues its curve) up to its checkpoint.

        Rows past ``upto_env_steps`` (the checkpoint's env steps: a run killed without a final
        checkpoint wrote them after its last one) belong to a timeline the resumed run does not
        continue: they are moved, verbatim, to ``progress.after-<env_steps>.csv`` and progress.csv
        keeps the rest, so its curve, its next evaluation and its summary follow one timeline.

        Returns:
            The file the later rows were set aside in, or None when there were none.
        """
        path = self.path / "progress.csv"
        if not path.exists():
            return None
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            raw = list(reader)
            fields = list(reader.fieldnames or PROGRESS_FIELDS)
        kept: list[dict[str, str]] = []
        later: list[dict[str, str]] = []
        for r in raw:
            past = upto_env_steps is not None and bool(r.get("env_steps")) and float(r["env_steps"]) > upto_env_steps
            (later if past else kept).append(r)
        aside = None
        if later:
            aside = self.path / f"progress.after-{upto_env_steps:012d}.csv"
            write_atomic(aside, _csv_text(fields, later).encode())
            write_atomic(path, _csv_text(fields, kept).encode())
        self.rows = [{k: int(float(v)) if k in ("env_steps", "updates", "episodes") else float(v)
                      for k, v in row.items() if v != "" and k is not None} for row in kept]
        return aside

    def write_summary(self, summary: dict[str, Any]) -> None:
        atomic_write(self.path / "summary.json", json.dumps(summary, indent=2) + "\n")

    def write_curve(self, env_id: str, threshold: float | None) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
        if self.rows:
            x = [r["env_steps"] for r in self.rows]
            mean = [r["eval_return_mean"] for r in self.rows]
            std = [r["eval_return_std"] for r in self.rows]
            ax.plot(x, mean, color="#0072B2", label="greedy eval (mean of episodes)")
            ax.fill_between(x, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                            color="#0072B2", alpha=0.2, linewidth=0)
        if threshold is not None:
            ax.axhline(threshold, color="#D55E00", linestyle="--", label=f"reward threshold {threshold:g}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("episode return")
        ax.set_title(env_id)
        ax.legend(loc="best")
        fig.tight_layout()
        fig.savefig(self.path / "curve.png")
        plt.close(fig)
