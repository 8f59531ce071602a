"""``python -m a2cper_dist.tune``: a hyperparameter search with Ray Tune and Optuna.

    python -m a2cper_dist.tune --env CartPole-v1 --trials 20 --seeds 0,1,2 --total-env-steps 50000 --out runs/tune-cp

Each trial is one setting of the search space (``configs/tune/a2cper.yaml``) run on every seed,
one seed after the other, as one Ray Tune trial whose placement group holds what its runs need
(a bundle for the trial's driver, and one for the learner, the replay and the env workers). Optuna's TPE
(``OptunaSearch``) proposes the settings; the first trial is the env's own config when it lies
in the space. After each seed the trial reports its objective so far, and the median rule (or
ASHA) stops a hopeless one before its other seeds. An embedded Ray runs one trial at a time, so
that no trial's seconds are another's; with ``--address`` the cluster runs as many side by side
as it has room for (``--max-concurrent`` caps them).

OUT holds ``trials.jsonl`` (every finished trial), ``results.md``, ``importances.json``,
``objective.png``, ``best.yaml`` (``launch --config OUT/best.yaml``), ``search.json`` (what was
asked), ``optuna.journal`` (Optuna's study, JSON lines) and each seed's run directory under
``runs/``. Run the same command again to continue a killed search: the finished trials are kept,
Optuna's study is loaded from OUT, and only the trials still missing are run.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from a2cper_dist import config as config_mod
from a2cper_dist import launch
from a2cper_dist.config import Config, ConfigError
from a2cper_dist.research import tune_results as tr
from a2cper_dist.research import tune_space as ts
from a2cper_dist.research.tune_space import Param, SeedResult

SPACE_FILE = Path("tune") / "a2cper.yaml"
"""The default search space, under ``configs/``: the working directory's first (as ``launch`` finds an env's config;
the image's /app/configs), then the repository's."""
DRIVER_CPUS = 0.5
"""Logical CPUs of a trial's first bundle: the trial's driver, which evaluates the greedy policy."""
INSTALL_HINT = "the tune extra is not installed: pip install -e '.[tune]' (Ray Tune and Optuna)"
STUDY = "a2cper-tune"


@dataclass(frozen=True)
class Search:
    """What one search runs: everything a trial needs, and what ``search.json`` records to resume it."""

    env_id: str
    config_path: str | None
    """The env's config file (``--config`` or ``configs/<env>.yaml``), absolute."""
    overrides: tuple[str, ...]
    """``run.env_id``, ``run.total_env_steps`` and the user's ``--set``, in that order."""
    seeds: tuple[int, ...]
    budget: int
    objective: str
    penalty: float
    space: tuple[Param, ...]
    early_stop: str
    out: str

    def config(self, settings: Mapping[str, Any], seed: int | None = None) -> Config:
        """The config of one seed's run with ``settings`` (a trial's; checkpoints off, stopping once solved)."""
        extra = ["checkpoint.every_seconds=0"]
        if self.objective != "auc":
            extra.append("run.early_stop=true")
        if seed is not None:
            extra.append(f"run.seed={seed}")
        return config_mod.load(self.config_path, [*self.overrides, *ts.overrides(settings), *extra])

    def key(self) -> dict[str, Any]:
        """What must match for a rerun with the same OUT to continue this search."""
        d = asdict(self)
        d["space"] = [asdict(p) for p in self.space]
        d.pop("out")
        return json.loads(json.dumps(d))


def base_sections(search: Search) -> dict[str, dict[str, Any]]:
    """The env's config as sections: its file, then ``run.env_id``, the budget and ``--set`` (for ``best.yaml``)."""
    doc: dict[str, dict[str, Any]] = {}
    layers = [config_mod.load_yaml(search.config_path)] if search.config_path else []
    layers += [config_mod.parse_override(text) for text in search.overrides]
    for layer in layers:
        for section, values in layer.items():
            doc.setdefault(section, {}).update(values or {})
    return doc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m a2cper_dist.tune",
                                description="Search A2CPER's settings with Ray Tune and Optuna: each trial is one "
                                            "setting run on every seed; the best is written as a config file.",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    p.add_argument("--env", default=None, help=f"gymnasium env id (default: {Config().run.env_id})")
    p.add_argument("--trials", type=int, default=20, help="trials in the whole search, resumed ones included "
                                                          "(default: 20)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds each trial runs (default: 0,1,2)")
    p.add_argument("--total-env-steps", type=int, default=None,
                   help="env-step budget of each seed's run (default: the env's config)")
    p.add_argument("--out", required=True, help="the search's directory; the same --out continues a killed search")
    p.add_argument("--space", default=None, help="YAML search space (default: configs/tune/a2cper.yaml)")
    p.add_argument("--objective", default="seconds", choices=list(ts.OBJECTIVES),
                   help="seconds: median seconds to solve (default); env_steps: median env steps to solve; "
                        "auc: mean area under the greedy-eval curve")
    p.add_argument("--penalty", type=float, default=ts.DEFAULT_PENALTY,
                   help="an unsolved seed counts as its budget times 1 + PENALTY (default: 1.0); for seconds, "
                        "the time it ran times 1 + PENALTY, ranked after every solved seed")
    p.add_argument("--early-stop", default="median", choices=["median", "asha", "none"],
                   help="stop hopeless trials after a seed: the median rule (default: worse than the median of 3 or "
                        "more trials at as many seeds), ASHA (the worse half at each rung: aggressive), or never")
    p.add_argument("--config", default=None, help="YAML config file (default: configs/<env>.yaml when it exists)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config field in every trial (repeatable), as launch --set")
    p.add_argument("--address", default=None,
                   help="run the trials on the Ray cluster at this address (e.g. 127.0.0.2:6379 or 'auto'); "
                        "default: an embedded local Ray, one trial at a time")
    p.add_argument("--node-ip", default=None, help="node IP of the embedded Ray (default: 127.0.0.2), as launch")
    p.add_argument("--max-concurrent", type=int, default=None,
                   help="trials side by side on a cluster (default: as many as fit; an embedded Ray runs one)")
    p.add_argument("--sampler-seed", type=int, default=0, help="seed of Optuna's TPE sampler (default: 0)")
    return p


def parse_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(","))
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2") from None
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds {text!r}: a seed is given twice")
    return seeds


def default_space() -> Path:
    """``configs/tune/a2cper.yaml`` in the working directory, else the repository's (which a pip install without
    the repository lacks: the error then names it)."""
    here = Path.cwd() / "configs" / SPACE_FILE
    return here if here.is_file() else launch.REPO_CONFIGS / SPACE_FILE


def resolve(args: argparse.Namespace) -> Search:
    """The search the flags ask for, checked: bad input raises ``ConfigError`` with a one-line message."""
    if args.trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {args.trials}")
    if not args.penalty >= 0 or not math.isfinite(args.penalty):
        raise ConfigError(f"--penalty must be a finite number >= 0, got {args.penalty}")
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise ConfigError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    seeds = parse_seeds(args.seeds)
    space = args.space or str(default_space())
    params = tuple(ts.load_space(space))
    env_id = args.env or Config().run.env_id
    path = Path(args.config) if args.config else launch.default_config_file(env_id)
    if path is not None and not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    searched = {p.key for p in params}
    for text in args.overrides:
        key = text.partition("=")[0].strip()
        if key in searched:
            raise ConfigError(f"--set {text!r}: {key} is searched (in {space}); drop it from one of the two")
    overrides = [f"run.env_id={env_id}"] if args.env or path is None else []
    if args.total_env_steps is not None:
        overrides.append(f"run.total_env_steps={args.total_env_steps}")
    overrides += args.overrides
    cfg = config_mod.load(path, overrides)
    if args.env and cfg.run.env_id != args.env:
        raise ConfigError(f"--env {args.env} disagrees with run.env_id={cfg.run.env_id} set in the config")
    ts.check_space(params, cfg)
    return Search(cfg.run.env_id, str(path.resolve()) if path else None, tuple(overrides), seeds,
                  cfg.run.total_env_steps, args.objective, float(args.penalty), params, args.early_stop,
                  str(Path(args.out).resolve()))


def bundles(cfg: Config) -> list[dict[str, float]]:
    """A trial's placement group: a bundle for the trial's driver, and one for all its run's actors.

    One bundle holds the replay, the learner and every env worker (their ``resources.*`` added
    up), because an actor created in a placement group takes whichever bundle Ray finds room in:
    with a bundle per actor, the replay (0.5 CPU) was seen to take half of the learner's (1 CPU)
    and leave the learner none large enough. So a trial's run sits on one node; trials spread.
    """
    res = cfg.resources
    run: dict[str, float] = {"CPU": res.learner_cpus + res.replay_cpus + cfg.worker.num_workers * res.worker_cpus}
    for custom in (res.learner_resources, res.replay_resources):
        for name, amount in custom.items():
            run[name] = run.get(name, 0.0) + float(amount)
    return [{"CPU": DRIVER_CPUS}, {k: float(v) for k, v in run.items() if v}]


def run_seed(search: Search, settings: Mapping[str, Any], seed: int, run_dir: Path) -> SeedResult:
    """One seed's run of a trial, on the Ray this process is connected to (the trial's placement group)."""
    from a2cper_dist.runtime.backends import BackendError
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env

    cfg = search.config(settings, seed)
    info = check_env(cfg.run.env_id, cfg.env)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with open(run_dir / "stdout.log", "w") as log:
        driver = Driver(cfg, info, run_dir, launched_at=t0, metrics_port=0,
                        echo=lambda line: print(line, file=log, flush=True))
        try:
            summary = driver.run()
        except BackendError as exc:
            return SeedResult(seed, False, 0, round(time.time() - t0, 2), None, str(exc).splitlines()[0])
    points = [(int(r["env_steps"]), float(r["eval_return_mean"])) for r in driver.run_dir.rows
              if r.get("eval_return_mean") is not None]
    auc = ts.curve_auc(points, search.budget) if points else None
    if summary["solved"]:
        return SeedResult(seed, True, int(summary["solved_at_env_steps"]), float(summary["solved_at_seconds"]), auc)
    return SeedResult(seed, False, int(summary["env_steps"]), float(summary["wall_seconds"]), auc)


def trainable(settings: dict[str, Any], search: Search) -> None:
    """A Tune trial: ``settings`` on each seed in turn, reporting the objective so far after each."""
    from ray import tune

    settings = {p.key: settings[p.key] for p in search.space}
    trial_id = tune.get_context().get_trial_id()
    results: list[SeedResult] = []
    for seed in search.seeds:
        run_dir = Path(search.out) / "runs" / f"trial-{trial_id}" / f"seed-{seed}"
        results.append(run_seed(search, settings, seed, run_dir))
        tune.report({"objective": ts.objective_value(results, search.objective, search.budget, search.penalty),
                     "seeds_done": len(results), "seed_results": json.dumps([asdict(r) for r in results]),
                     "run_dir": str(run_dir)})


def _error_line(trial: Any) -> str:
    path = getattr(trial, "error_file", None)
    try:
        lines = [line for line in Path(path).read_text().splitlines() if line.strip()] if path else []
    except OSError:
        lines = []
    return lines[-1].strip() if lines else "the trial failed"


def make_callback(search: Search, total: int, records: list[tr.TrialRecord], defaults: dict[str, Any],
                  echo=print):
    """A Tune callback, in this process: records each finished trial, prints its line, rewrites OUT."""
    from ray import tune

    out = Path(search.out)
    header = f"Tuning {search.env_id}: {ts.OBJECTIVES[search.objective][1]}, seeds " \
             f"{','.join(map(str, search.seeds))}, {search.budget:,} env steps per run"
    base = base_sections(search)

    class Recorder(tune.Callback):
        def _finish(self, trial: Any, error: str | None) -> None:
            result = trial.last_result or {}
            seeds = [SeedResult(**s) for s in json.loads(result.get("seed_results", "[]"))]
            settings = {p.key: trial.config.get(p.key) for p in search.space}
            if error is not None:
                status = "error"
            else:
                status = "complete" if len(seeds) == len(search.seeds) else "stopped"
            objective = float(result["objective"]) if seeds and "objective" in result else None
            run_dirs = [str(Path(result["run_dir"]).parent)] if "run_dir" in result else []
            record = tr.TrialRecord(len(records) + 1, settings, seeds, objective, status, error, run_dirs)
            records.append(record)
            tr.append_record(out, record)
            echo(tr.progress_line(record, total, search.objective, tr.best(records, search.objective), defaults))
            try:
                tr.write_all(out, records, search.space, search.objective, defaults, base, header)
            except OSError as exc:
                echo(f"could not write the results to {out}: {exc.strerror or exc}")

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._finish(trial, None)

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._finish(trial, _error_line(trial))

    return Recorder()


def open_study(search: Search, direction: Literal["minimize", "maximize"]):
    """Optuna's study in OUT (a JSON-lines journal, no pickle); trials a kill left running are marked failed."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(Path(search.out) / "optuna.journal")))
    study = optuna.create_study(storage=storage, study_name=STUDY, direction=direction, load_if_exists=True)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    return storage, study


def scheduler(search: Search):
    from ray.tune.schedulers import ASHAScheduler, MedianStoppingRule

    if search.early_stop == "none" or len(search.seeds) < 2:
        return None
    mode = ts.OBJECTIVES[search.objective][0]
    if search.early_stop == "median":
        return MedianStoppingRule(time_attr="seeds_done", metric="objective", mode=mode, grace_period=1,
                                  min_samples_required=3)
    return ASHAScheduler(time_attr="seeds_done", metric="objective", mode=mode, max_t=len(search.seeds),
                         grace_period=1, reduction_factor=2)


def check_resume(search: Search, out: Path) -> None:
    path = out / "search.json"
    if path.is_file():
        try:
            saved = json.loads(path.read_text())
        except ValueError:
            raise ConfigError(f"--out {out}: its search.json is damaged; use a new --out") from None
        if saved != search.key():
            changed = sorted(k for k in set(saved) | set(search.key()) if saved.get(k) != search.key().get(k))
            raise ConfigError(f"--out {out} holds another search (it differs in {', '.join(changed)}); "
                              "give the same flags to continue it, or a new --out")
    elif out.exists() and any(out.iterdir()):
        raise ConfigError(f"--out {out} exists and holds no search.json; give a new or empty directory")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from a2cper_dist.runtime import netaddr
    from a2cper_dist.runtime.envs import EnvError, check_env

    try:
        search = resolve(args)
        base_cfg = search.config({})
        info = check_env(search.env_id)
        if base_cfg.network.encoder == "attention" and info.encoder.dim < 2:
            raise ConfigError(f"{search.env_id} has a single observation feature; attention needs two or more "
                              "tokens: use --set network.encoder=mlp")
        out = Path(search.out)
        check_resume(search, out)
        if args.address:
            launch.check_address(args.address)
        try:
            import optuna  # noqa: F401
            from ray import tune  # noqa: F401
        except ImportError:
            raise ConfigError(INSTALL_HINT) from None
    except (ConfigError, EnvError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(f"error: cannot reach the Ray cluster: {exc}", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    (out / "search.json").write_text(json.dumps(search.key(), indent=2) + "\n")
    records = tr.read_records(out)
    todo = args.trials - len(records)
    defaults = ts.defaults_of(search.space, base_cfg)
    if todo <= 0:
        print(f"{len(records)} trials already finished in {out}; nothing to run (raise --trials to run more)")
        return 0
    print(f"tune: {search.env_id}, {args.trials} trials ({len(records)} already finished), seeds "
          f"{','.join(map(str, search.seeds))}, {search.budget:,} env steps each, objective "
          f"{ts.OBJECTIVES[search.objective][1]}; out {out}", flush=True)
    node_ip = netaddr.node_ip(args.node_ip, embedded=args.address is None)
    return run_search(search, args, records, todo, defaults, node_ip)


def run_search(search: Search, args: argparse.Namespace, records: list[tr.TrialRecord], todo: int,
               defaults: dict[str, Any], node_ip: str) -> int:
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's own table stays off (verbose=0): one line per trial
    import ray
    from ray import tune
    from ray.tune.search.optuna import OptunaSearch

    out = Path(search.out)
    mode = ts.OBJECTIVES[search.objective][0]
    storage, study = open_study(search, "maximize" if mode == "max" else "minimize")
    first = [defaults] if not study.trials and all(p.contains(defaults[p.key]) for p in search.space) else None
    searcher = OptunaSearch({p.key: p.distribution() for p in search.space}, metric="objective", mode=mode,
                            points_to_evaluate=first, study_name=STUDY, storage=storage,
                            seed=args.sampler_seed + len(study.trials))  # a resumed search draws anew
    per_trial = bundles(search.config({}))
    if args.address is None:
        need = sum(b.get("CPU", 0.0) for b in per_trial)
        ray.init(address="local", _node_ip_address=node_ip, num_cpus=max(os.cpu_count() or 1, math.ceil(need)),
                 include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        concurrent = 1
    else:
        ray.init(address=args.address, logging_level=logging.WARNING, log_to_driver=False)
        concurrent = args.max_concurrent
    session = sum(1 for _ in (out / "ray_tune").glob("session-*")) if (out / "ray_tune").is_dir() else 0
    try:
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(trainable, search=search),
                                tune.PlacementGroupFactory(per_trial)),
            tune_config=tune.TuneConfig(search_alg=searcher, scheduler=scheduler(search), num_samples=todo,
                                        max_concurrent_trials=concurrent),
            run_config=tune.RunConfig(name=f"session-{session}", storage_path=str(out / "ray_tune"), verbose=0,
                                      callbacks=[make_callback(search, args.trials, records, defaults)]))
        tuner.fit()
    except KeyboardInterrupt:
        print(f"interrupted; continue with the same command (--out {out})", file=sys.stderr)
        return 130
    finally:
        ray.shutdown()
    if len(records) < args.trials:  # Tune ends fit() on Ctrl-C / SIGTERM, with what it had
        print(f"interrupted after {len(records)} of {args.trials} trials; continue with the same command "
              f"(--out {out})", file=sys.stderr)
        return 130
    top = tr.best(records, search.objective)
    if top is None:
        print(f"no trial ran every seed; see {out / 'results.md'}")
        return 1
    value = tr.objective_text(top.objective, search.objective)
    print(f"best: trial {top.trial}, {ts.OBJECTIVES[search.objective][1]} {value}; "
          f"train with: python -m a2cper_dist.launch --config {out / 'best.yaml'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
