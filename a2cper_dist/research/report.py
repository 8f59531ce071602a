"""The experiment's report: figures, tables and ``report.md`` from the runs' progress.csv files.

Steps to threshold is the first greedy evaluation (mean of ``eval_episodes`` episodes) at or
above the env's reward threshold; a run that never gets there counts as not solved (infinity
in the medians, so a median over seeds says "not solved" when most seeds did not). Area under
the curve is the eval return averaged over the budget (trapezoids), so it rewards learning
early and staying there. Fluctuation is the standard deviation of a run's eval returns from its
first eval at the threshold to the end, averaged over the seeds that got there (the paper's
"steadier curves"; a run that never learns is not steady, so it has none).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

COLOURS = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#000000", "#F0E442"]
"""Okabe & Ito's colour-blind-safe palette."""
STYLES = ["-", "--", "-.", ":"]
MAIN_ORDER = ["a2cper", "dqn", "reinforce", "ac", "acer", "sb3-dqn-zoo"]
PAPER_CLAIMS = {
    "CartPole-v1": ("A2CPER reaches its first peak around 100 iterations; the other algorithms take about "
                    "200-300.", 100),
    "Acrobot-v1": ("A2CPER converges within about 200 iterations, without the regressions the others show.", 200),
    "MountainCar-v0": ("A2CPER converges within about 20 iterations.", 20),
}
"""The paper's claim per env and its number of "iterations", which we read as training episodes."""
CLAIM_SLACK = 1.5
"""A claim of about N iterations holds when the median is at most 1.5 N episodes."""


def read_progress(path: Path) -> list[dict[str, float]]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def load_runs(out: Path) -> list[dict[str, Any]]:
    """Every run under OUT/runs/<env>/<variant>/seed-<s> that finished (its experiment.json says returncode 0)."""
    runs = []
    for marker in sorted((out / "runs").glob("*/*/seed-*/experiment.json")):
        run_dir = marker.parent
        done = json.loads(marker.read_text())
        progress = run_dir / "progress.csv"
        if done.get("returncode") != 0 or not progress.exists():
            runs.append({"env": run_dir.parent.parent.name, "variant": run_dir.parent.name,
                         "seed": int(run_dir.name.split("-")[1]), "failed": True, "rows": []})
            continue
        summary = json.loads((run_dir / "summary.json").read_text())
        runs.append({"env": run_dir.parent.parent.name, "variant": run_dir.parent.name,
                     "seed": int(run_dir.name.split("-")[1]), "failed": False, "rows": read_progress(progress),
                     "summary": summary})
    return runs


def threshold_of(env_id: str) -> float | None:
    return gym.spec(env_id).reward_threshold


def first_at(rows: list[dict[str, float]], threshold: float | None, key: str) -> float:
    """``key`` (env_steps or episodes) at the first eval >= threshold; inf when never."""
    if threshold is None:
        return math.inf
    for r in rows:
        if r["eval_return_mean"] >= threshold:
            return r.get(key, math.nan)
    return math.inf


def auc(rows: list[dict[str, float]]) -> float:
    """Eval return averaged over env steps (trapezoids from the first eval to the last)."""
    if len(rows) < 2:
        return rows[0]["eval_return_mean"] if rows else math.nan
    x = np.array([r["env_steps"] for r in rows])
    y = np.array([r["eval_return_mean"] for r in rows])
    return float(np.sum((y[1:] + y[:-1]) / 2 * np.diff(x)) / (x[-1] - x[0]))


def fluctuation(rows: list[dict[str, float]], threshold: float | None) -> float:
    """Std of the eval returns from the first one at the threshold on; NaN when it is never reached."""
    first = next((i for i, r in enumerate(rows) if threshold is not None and r["eval_return_mean"] >= threshold), None)
    if first is None:
        return math.nan
    return float(np.std([r["eval_return_mean"] for r in rows[first:]]))


def quantiles(values: list[float]) -> tuple[float, float, float]:
    """(25th, 50th, 75th) percentiles, ``nearest`` so that infinities (not solved) stay infinite."""
    a = np.sort(np.asarray(values, dtype=float))
    return tuple(float(np.quantile(a, q, method="nearest")) for q in (0.25, 0.5, 0.75))  # type: ignore[return-value]


def summarize(runs: list[dict[str, Any]], env_id: str, variant: str,
              seeds: set[int] | None = None) -> dict[str, Any] | None:
    """The table row of one (env, variant) over its seeds (or only ``seeds``)."""
    mine = [r for r in runs if r["env"] == env_id and r["variant"] == variant and (seeds is None or r["seed"] in seeds)]
    ok = [r for r in mine if not r["failed"] and r["rows"]]
    if not mine:
        return None
    threshold = threshold_of(env_id)
    steps = [first_at(r["rows"], threshold, "env_steps") for r in ok]
    episodes = [first_at(r["rows"], threshold, "episodes") for r in ok]
    finals = [r["rows"][-1]["eval_return_mean"] for r in ok]
    return {
        "env": env_id, "variant": variant, "seeds": len(mine), "failed": len(mine) - len(ok),
        "solved": sum(math.isfinite(s) for s in steps), "threshold": threshold,
        "steps_to_threshold": steps, "steps_quantiles": quantiles(steps) if steps else None,
        "episodes_to_threshold": episodes, "episodes_quantiles": quantiles(episodes) if episodes else None,
        "final_return_mean": float(np.mean(finals)) if finals else math.nan,
        "final_return_std": float(np.std(finals)) if finals else math.nan,
        "auc": float(np.mean([auc(r["rows"]) for r in ok])) if ok else math.nan,
        "fluctuation": _nanmean([fluctuation(r["rows"], threshold) for r in ok]),
        "wall_seconds": float(np.median([r["summary"]["wall_seconds"] for r in ok])) if ok else math.nan,
        "budget": int(max(r["rows"][-1]["env_steps"] for r in ok)) if ok else 0,
    }


def _nanmean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def fmt_steps(q: tuple[float, float, float] | None, solved: int, seeds: int) -> str:
    if q is None:
        return "-"
    lo, med, hi = (f"{v / 1000:.1f}k" if math.isfinite(v) else "not solved" for v in q)
    if med == "not solved":
        return f"not solved ({solved}/{seeds} solved)"
    return f"{med} [{lo}, {hi}]"


def fmt_num(v: float, digits: int = 1) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:,.{digits}f}"


def table_markdown(rows: list[dict[str, Any]]) -> str:
    head = ("| env | algorithm | solved | env steps to threshold, median [IQR] | episodes to threshold, median "
            "| final eval return | AUC | fluctuation | wall s (median) |\n|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        ep = r["episodes_quantiles"][1] if r["episodes_quantiles"] else math.inf
        lines.append(
            f"| {r['env']} | {r['variant']} | {r['solved']}/{r['seeds']}"
            f"{' (' + str(r['failed']) + ' failed)' if r['failed'] else ''} "
            f"| {fmt_steps(r['steps_quantiles'], r['solved'], r['seeds'])} "
            f"| {fmt_num(ep, 0) if math.isfinite(ep) else 'not solved'} "
            f"| {fmt_num(r['final_return_mean'])} ± {fmt_num(r['final_return_std'])} | {fmt_num(r['auc'])} "
            f"| {fmt_num(r['fluctuation'])} | {fmt_num(r['wall_seconds'], 0)} |")
    return head + "\n".join(lines) + "\n"


def aligned(runs: list[dict[str, Any]], key: str, eval_every: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs' ``key`` interpolated onto one grid of env steps (multiples of eval_every that every run spans).

    Evaluations land a little after each multiple (the driver checks between polls; fast
    on-policy runs overshoot by up to a poll's worth of steps), so the curves are interpolated.

    Returns:
        x [T], y [seeds, T]
    """
    series = [(np.array([row["env_steps"] for row in r["rows"]], float),
               np.array([row.get(key, math.nan) for row in r["rows"]], float)) for r in runs]
    if not series:
        return np.zeros(0), np.zeros((0, 0))
    start, stop = max(xs[0] for xs, _ in series), min(xs[-1] for xs, _ in series)
    grid = np.arange(math.ceil(start / eval_every), math.floor(stop / eval_every) + 1) * eval_every
    grid = np.unique(np.concatenate([[start], grid[(grid >= start) & (grid <= stop)], [stop]]))
    return grid, np.array([np.interp(grid, xs, ys) for xs, ys in series])


def plot_env(runs: list[dict[str, Any]], env_id: str, variants: list[str], eval_every: int, path: Path,
             title: str, xmax: int | None = None) -> None:
    """Mean over seeds, and a band of one standard deviation clipped to the seeds' range; up to ``xmax`` steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=110)
    threshold = threshold_of(env_id)
    for i, variant in enumerate(variants):
        mine = [r for r in runs if r["env"] == env_id and r["variant"] == variant and not r["failed"] and r["rows"]]
        if not mine:
            continue
        colour, style = COLOURS[i % len(COLOURS)], STYLES[(i // len(COLOURS) + i) % len(STYLES)]
        for ax, key in zip(axes, ("eval_return_mean", "eval_length_mean")):
            x, y = aligned(mine, key, eval_every)
            if not len(x):
                continue
            if xmax is not None:
                keep = x <= xmax
                x, y = x[keep], y[:, keep]
            mean, std = np.nanmean(y, axis=0), np.nanstd(y, axis=0)
            low, high = np.maximum(mean - std, np.nanmin(y, axis=0)), np.minimum(mean + std, np.nanmax(y, axis=0))
            ax.plot(x, mean, color=colour, linestyle=style, linewidth=1.8, label=f"{variant} ({len(mine)} seeds)")
            ax.fill_between(x, low, high, color=colour, alpha=0.15, linewidth=0)
    if threshold is not None:
        axes[0].axhline(threshold, color="#777777", linestyle=":", linewidth=1, label=f"threshold {threshold:g}")
    axes[0].set_ylabel("mean greedy eval return")
    axes[1].set_ylabel("mean greedy eval episode length")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{title} (line: mean over seeds; band: ± one standard deviation, within the seeds' range)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def ordered(names: set[str]) -> list[str]:
    return [n for n in MAIN_ORDER if n in names] + sorted(names - set(MAIN_ORDER))


def _median_text(q: tuple[float, float, float] | None) -> str:
    return f"{q[1]:,.0f}" if q is not None and math.isfinite(q[1]) else "not solved"


def claims(rows: list[dict[str, Any]], envs: list[str]) -> list[str]:
    """The paper's claims next to the measurements, each with a plain verdict (``rows`` in the table's order)."""
    out = []
    by = {(r["env"], r["variant"]): r for r in rows}
    for env_id in envs:
        mine = by.get((env_id, "a2cper"))
        if mine is None:
            continue
        others = [r for (e, v), r in by.items() if e == env_id and v != "a2cper" and not v.startswith("a2cper-")]
        text, iters = PAPER_CLAIMS.get(env_id, ("", None))
        med_ep = mine["episodes_quantiles"][1] if mine["episodes_quantiles"] else math.inf
        med_steps = mine["steps_quantiles"][1] if mine["steps_quantiles"] else math.inf
        if iters is not None:
            holds = math.isfinite(med_ep) and med_ep <= CLAIM_SLACK * iters
            got = f"{med_ep:,.0f} training episodes" if math.isfinite(med_ep) else "not solved in most seeds"
            theirs = ", ".join(f"{r['variant']} {_median_text(r['episodes_quantiles'])}" for r in others)
            out.append(f"- **{env_id}**, paper: \"{text}\" Measured: A2CPER's median is {got} to the threshold "
                       f"({mine['solved']}/{mine['seeds']} seeds solved). **{'Holds' if holds else 'Does not hold'}** "
                       f"(criterion: at most {CLAIM_SLACK:g} x {iters} episodes)."
                       + (f" The others' medians, in episodes: {theirs}." if others else ""))
        faster: list[str]
        slower: list[str]
        faster, slower = [], []
        for r in others:
            their_steps = r["steps_quantiles"][1] if r["steps_quantiles"] else math.inf
            (faster if med_steps < their_steps else slower).append(
                f"{r['variant']} ({their_steps / 1000:.1f}k)" if math.isfinite(their_steps)
                else f"{r['variant']} (not solved)")
        if others:
            ours = f"{med_steps / 1000:.1f}k" if math.isfinite(med_steps) else "not solved"
            verdict = "Holds" if not slower else "Does not hold"
            out.append(f"- **{env_id}**, faster convergence: A2CPER's median env steps to the threshold is {ours}. "
                       f"Fewer than: {', '.join(faster) or 'none'}. Not fewer than: {', '.join(slower) or 'none'}. "
                       f"**{verdict}**" + (" against every baseline." if not slower else "."))
            above = [r for r in others if r["auc"] >= mine["auc"]]
            out.append(f"- **{env_id}**, area under the curve (learning early and staying there; not a claim of the "
                       f"paper): A2CPER {fmt_num(mine['auc'])}; "
                       + ("the highest of all." if not above else
                          "not the highest: "
                          + ", ".join(f"{r['variant']} ({fmt_num(r['auc'])})" for r in above) + "."))
            rivals = [r for r in others if math.isfinite(r["fluctuation"])]
            if math.isfinite(mine["fluctuation"]) and rivals:
                steadier = [r for r in rivals if mine["fluctuation"] < r["fluctuation"]]
                rest = [r for r in rivals if r not in steadier]
                fl = lambda rs: ", ".join(f"{r['variant']} ({fmt_num(r['fluctuation'])})" for r in rs) or "none"  # noqa: E731
                out.append(f"- **{env_id}**, steadier curves: A2CPER's fluctuation after reaching the threshold is "
                           f"{fmt_num(mine['fluctuation'])}. Lower than: {fl(steadier)}. Not lower than: {fl(rest)}. "
                           f"**{'Holds' if not rest else 'Does not hold'}**"
                           + (" against every baseline that reached the threshold." if not rest else "."))
            else:
                out.append(f"- **{env_id}**, steadier curves: not measurable (A2CPER or every baseline never reached "
                           "the threshold).")
    return out


def ablation_lines(rows: list[dict[str, Any]], suite: dict[str, Any]) -> list[str]:
    """One line per ablation: what removing the component changed, measured."""
    full = {r["env"]: r for r in rows if r["variant"] == "a2cper"}
    out = []
    for r in rows:
        base = full.get(r["env"])
        if r["variant"] == "a2cper" or base is None:
            continue
        change = ", ".join(suite["variants"].get(r["variant"], {}).get("set", [])) or "?"
        steps = lambda x: _median_text(x["steps_quantiles"]) if not x["steps_quantiles"] or not math.isfinite(  # noqa: E731
            x["steps_quantiles"][1]) else f"{x['steps_quantiles'][1] / 1000:.1f}k"
        out.append(f"- **{r['variant']}** (`{change}`, {r['env']}): median env steps to the threshold "
                   f"{steps(base)} -> {steps(r)}, "
                   f"solved {base['solved']}/{base['seeds']} -> {r['solved']}/{r['seeds']}, "
                   f"AUC {fmt_num(base['auc'])} -> {fmt_num(r['auc'])}, fluctuation {fmt_num(base['fluctuation'])} -> "
                   f"{fmt_num(r['fluctuation'])}, final {fmt_num(base['final_return_mean'])} -> "
                   f"{fmt_num(r['final_return_mean'])}, wall {fmt_num(base['wall_seconds'], 0)} -> "
                   f"{fmt_num(r['wall_seconds'], 0)} s.")
    return out


def write_report(out: Path, suite: dict[str, Any]) -> Path:
    """Writes OUT/report/{report.md, table.md, results.json, <env>.png, ablations-<env>.png}; returns report.md."""
    runs = load_runs(out)
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    eval_every = int(suite["eval_every"])
    ablations = {n for n, v in suite["variants"].items() if v.get("ablation")}
    envs = list(suite["envs"])
    main_rows, ablation_rows, figures = [], [], []
    for env_id in envs:
        present = {r["variant"] for r in runs if r["env"] == env_id}
        main = ordered(present - ablations)
        for v in main:
            row = summarize(runs, env_id, v)
            if row:
                main_rows.append(row)
        if main:
            common = int(suite["envs"][env_id])
            name = f"{env_id}.png"
            plot_env(runs, env_id, main, eval_every, rep / name, f"{env_id}, the first {common:,} env steps", common)
            figures.append(name)
            if any(r["budget"] > common for r in main_rows if r["env"] == env_id):
                name = f"{env_id}-full.png"
                plot_env(runs, env_id, main, eval_every, rep / name, f"{env_id}, every run's whole budget")
                figures.append(name)
        abl = sorted(present & ablations)
        if abl:
            # A2CPER on the ablations' seeds only, so that every row of the table has the same seeds.
            seeds = {r["seed"] for r in runs if r["env"] == env_id and r["variant"] in abl}
            for v in ["a2cper", *abl] if "a2cper" in present else abl:
                row = summarize(runs, env_id, v, seeds)
                if row:
                    ablation_rows.append(row)
            name = f"ablations-{env_id}.png"
            same = [r for r in runs if r["seed"] in seeds]
            plot_env(same, env_id, ["a2cper", *abl] if "a2cper" in present else abl, eval_every, rep / name,
                     f"{env_id}: A2CPER ablations, seeds {sorted(seeds)}")
            figures.append(name)
    table = table_markdown(main_rows)
    (rep / "table.md").write_text(table)
    (rep / "results.json").write_text(json.dumps(_finite({"suite": suite, "main": main_rows,
                                                          "ablations": ablation_rows}), indent=2) + "\n")
    lines = [
        "# A2CPER against its baselines", "",
        f"Command: `{suite.get('command', '')}`", "",
        f"Seeds {suite['seeds']}; greedy evaluation of {suite['eval_episodes']} episodes every {eval_every:,} env "
        "steps; runs never stop early. Budgets (env steps): "
        + ", ".join(f"{e} {b:,}" for e, b in suite["envs"].items())
        + "".join(f"; {n}: " + ", ".join(f"{e} {b:,}" for e, b in v["budget"].items())
                  for n, v in suite["variants"].items() if v.get("budget")) + ".", "",
        "## Results", "", table,
        "Steps to threshold: the first evaluation at or above the env's reward threshold; IQR over seeds; "
        "'not solved' counts as infinite. Episodes: training episodes (all env workers) by then. Final: the last "
        "evaluation, mean ± std over seeds. AUC: eval return averaged over the budget. Fluctuation: std of the eval "
        "return from the first evaluation at the threshold to the end, mean over the seeds that reached it (lower is "
        "steadier). Wall: seconds per run, with `--jobs` runs sharing the machine (and whatever else ran on it): "
        "a rough cost, not a benchmark.", "",
        *[f"![{f}]({f})" for f in figures if not f.startswith("ablations")], "",
        "## The paper's claims, measured", "", *claims(main_rows, envs), "",
    ]
    if ablation_rows:
        lines += ["## Ablations of A2CPER", "", "Every row on the same seeds. Against full A2CPER:", "",
                  *ablation_lines(ablation_rows, suite), "", table_markdown(ablation_rows),
                  *[f"![{f}]({f})" for f in figures if f.startswith("ablations")], ""]
    path = rep / "report.md"
    path.write_text("\n".join(lines))
    return path


def _finite(o: Any) -> Any:
    """JSON has no infinity: not solved (or not measured) becomes null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o
