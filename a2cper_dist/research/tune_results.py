"""What ``python -m a2cper_dist.tune`` writes to its ``--out`` directory, from the trial records alone.

Each finished trial is one JSON line of ``trials.jsonl`` (a ``TrialRecord``); everything else is
rewritten from those lines after each trial, so a killed search leaves them current:

- ``results.md``: the trials sorted by the objective (complete ones first), each seed's env
  steps, seconds and solved, and the settings that differ from the env's config;
- ``importances.json``: Optuna's parameter importances over the complete trials (or why none);
- ``objective.png``: the objective of each trial and the best so far;
- ``best.yaml``: the env's config with the best complete trial's settings, for ``launch --config``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from a2cper_dist.persist.rundir import atomic_write
from a2cper_dist.research import tune_space as ts
from a2cper_dist.research.tune_space import Param, SeedResult

RECORDS = "trials.jsonl"


@dataclass(frozen=True)
class TrialRecord:
    """One finished trial.

    Attributes:
        trial: its number in the search, from 1, in the order trials finished.
        settings: ``section.field`` -> value, for every searched key.
        seeds: each seed's result, in the order run.
        objective: the objective over ``seeds`` (None when the trial failed before any seed ended).
        status: ``complete`` (every seed ran), ``stopped`` (early-stopped as hopeless) or ``error``.
        error: the failure's last line, for ``error``.
        run_dirs: where each seed's run wrote its files (on the node that ran it).
    """

    trial: int
    settings: dict[str, Any]
    seeds: list[SeedResult]
    objective: float | None
    status: str
    error: str | None = None
    run_dirs: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=False)

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> TrialRecord:
        return TrialRecord(int(d["trial"]), dict(d["settings"]), [SeedResult(**s) for s in d["seeds"]],
                           None if d["objective"] is None else float(d["objective"]), str(d["status"]),
                           d.get("error"), list(d.get("run_dirs", [])))


def read_records(out: Path) -> list[TrialRecord]:
    """The trials recorded in ``out/trials.jsonl``; a last line cut off by a kill is left out."""
    path = out / RECORDS
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(TrialRecord.from_dict(json.loads(line)))
        except (ValueError, KeyError, TypeError):
            continue
    return records


def append_record(out: Path, record: TrialRecord) -> None:
    with open(out / RECORDS, "a") as f:
        f.write(record.to_json() + "\n")
        f.flush()


def ranked(records: Sequence[TrialRecord], objective: str) -> list[TrialRecord]:
    """Complete trials by the objective (best first), then early-stopped ones, then failed ones."""
    sign = -1.0 if ts.OBJECTIVES[objective][0] == "max" else 1.0
    order = {"complete": 0, "stopped": 1, "error": 2}
    return sorted(records, key=lambda r: (order.get(r.status, 3),
                                          math.inf if r.objective is None else sign * r.objective, r.trial))


def best(records: Sequence[TrialRecord], objective: str) -> TrialRecord | None:
    """The best complete trial (every seed run, none failed), or None."""
    complete = [r for r in ranked(records, objective) if r.status == "complete" and r.objective is not None
                and math.isfinite(r.objective) and not any(s.error for s in r.seeds)]
    return complete[0] if complete else None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:,.0f}" if math.isfinite(value) and abs(value) >= 1e4 else f"{value:.4g}"
    return str(value)


def objective_text(value: float | None, objective: str) -> str:
    """The objective as a person reads it: a seconds objective past ``UNSOLVED_SECONDS`` (the median seed
    unsolved) shows as ``unsolved (265 s with the penalty)``, not as the 1,000,265 it ranks by."""
    if value is not None and objective == "seconds" and math.isfinite(value) and value >= ts.UNSOLVED_SECONDS:
        return f"unsolved ({value - ts.UNSOLVED_SECONDS:,.0f} s with the penalty)"
    return _fmt(value)


def settings_text(settings: Mapping[str, Any], defaults: Mapping[str, Any]) -> str:
    diff = ts.differing(settings, defaults)
    return ", ".join(f"{k}={_fmt(v)}" for k, v in diff.items()) or "the env's config"


def progress_line(record: TrialRecord, total: int, objective: str, best_so_far: TrialRecord | None,
                  defaults: Mapping[str, Any]) -> str:
    """``trial 3/20: learner.tau=0.01, ... | median seconds to solve 14.2 (3/3 solved) | best 12.1 (trial 1)``."""
    name = ts.OBJECTIVES[objective][1]
    solved = sum(s.solved for s in record.seeds)
    if record.status == "error":
        result = f"failed: {record.error}"
    else:
        stopped = ", stopped early" if record.status == "stopped" else ""
        result = f"{name} {objective_text(record.objective, objective)} ({solved}/{len(record.seeds)} solved{stopped})"
    best_text = (f"best {objective_text(best_so_far.objective, objective)} (trial {best_so_far.trial})" if best_so_far
                 else "best: none yet")
    return f"trial {record.trial}/{total}: {settings_text(record.settings, defaults)} | {result} | {best_text}"


def _mark(s: SeedResult) -> str:
    if s.error:
        return f" x ({s.error[:80]})".replace("|", "/")
    return "" if s.solved else " x"


def table(records: Sequence[TrialRecord], objective: str, defaults: Mapping[str, Any], header: str) -> str:
    """``results.md``: the trials sorted by the objective."""
    lines = [f"# {header}", "", f"Objective: {ts.OBJECTIVES[objective][1]} ({ts.OBJECTIVES[objective][0]}imised). "
             "Each seed: env steps / seconds to solve, or to the end of its budget (x: unsolved, with the error of a "
             "failed run).", "",
             "| rank | trial | status | objective | seeds | settings (differing from the env's config) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for rank, r in enumerate(ranked(records, objective), 1):
        seeds = "; ".join(f"{s.seed}: {s.env_steps:,} / {s.seconds:.1f} s{_mark(s)}" for s in r.seeds)
        status = r.status if r.status != "error" else f"error: {r.error}"
        value = objective_text(r.objective, objective)
        lines.append(f"| {rank} | {r.trial} | {status.replace('|', '/')} | {value} | {seeds} | "
                     f"{settings_text(r.settings, defaults)} |")
    return "\n".join(lines) + "\n"


def importances(records: Sequence[TrialRecord], params: Sequence[Param], objective: str) -> dict[str, Any]:
    """Optuna's parameter importances (fANOVA) over the complete trials, or ``{"note": why not}``."""
    complete = [r for r in records if r.status == "complete" and r.objective is not None and math.isfinite(r.objective)]
    if len(complete) < 2:
        return {"note": f"needs two or more complete trials with a finite objective, has {len(complete)}"}
    try:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        dists = {p.key: p.distribution() for p in params}
        study = optuna.create_study(direction="maximize" if ts.OBJECTIVES[objective][0] == "max" else "minimize")
        for r in complete:
            study.add_trial(optuna.trial.create_trial(params={k: r.settings[k] for k in dists}, distributions=dists,
                                                      value=r.objective))
        values = optuna.importance.get_param_importances(study)
    except Exception as exc:  # e.g. every trial with one objective value: nothing to attribute
        return {"note": f"not computable: {type(exc).__name__}: {exc}"}
    return {"importances": {k: round(float(v), 4) for k, v in values.items()}, "trials": len(complete)}


def plot(records: Sequence[TrialRecord], objective: str, path: Path) -> None:
    """The objective of each trial (dots: complete, crosses: stopped early) and the best so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    by_trial = sorted((r for r in records if r.objective is not None), key=lambda r: r.trial)
    for status, marker in (("complete", "o"), ("stopped", "x")):
        rs = [r for r in by_trial if r.status == status]
        ax.scatter([r.trial for r in rs], [float(r.objective or 0.0) for r in rs], marker=marker, label=status)
    xs, ys, current = [], [], None
    for r in by_trial:
        if r.status == "complete" and ts.is_better(r.objective, current, objective):  # type: ignore[arg-type]
            current = r.objective
        if current is not None:
            xs.append(r.trial)
            ys.append(current)
    if xs:
        ax.step(xs, ys, where="post", color="black", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel(ts.OBJECTIVES[objective][1])
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def best_yaml(base_sections: Mapping[str, Mapping[str, Any]], record: TrialRecord, comment: str) -> str:
    """The env's config (its file, env, budget and ``--set``) with ``record``'s settings, for ``launch --config``."""
    doc: dict[str, dict[str, Any]] = {k: dict(v) for k, v in base_sections.items()}
    for key, value in record.settings.items():
        section, name = key.split(".", 1)
        doc.setdefault(section, {})[name] = value
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    return head + yaml.safe_dump(doc, sort_keys=False)


def write_all(out: Path, records: Sequence[TrialRecord], params: Sequence[Param], objective: str,
              defaults: Mapping[str, Any], base_sections: Mapping[str, Mapping[str, Any]], header: str) -> None:
    """Rewrites ``results.md``, ``importances.json``, ``objective.png`` and ``best.yaml`` from ``records``."""
    atomic_write(out / "results.md", table(records, objective, defaults, header))
    atomic_write(out / "importances.json", json.dumps(importances(records, params, objective), indent=2) + "\n")
    plot(records, objective, out / "objective.png")
    top = best(records, objective)
    if top is not None:
        seeds = ",".join(str(s.seed) for s in top.seeds)
        comment = (f"{header}: trial {top.trial} of {len(records)} finished, "
                   f"{ts.OBJECTIVES[objective][1]} {objective_text(top.objective, objective)} over seeds {seeds} "
                   f"({sum(s.solved for s in top.seeds)}/{len(top.seeds)} solved); every trial: {RECORDS}")
        atomic_write(out / "best.yaml", best_yaml(base_sections, top, comment))
