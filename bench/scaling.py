"""Throughput against env workers on a latency-bound env, and what each process of the data path costs.

    python -m bench.scaling                                   # the sweep: ~10 minutes
    python -m bench.scaling --workers 1,2 --wide 1x8 --seconds 8 --no-startup   # a quick look

Each point is a fresh embedded Ray (on 127.0.0.2) running the real ``RayBackend`` (the driver's
own polling, no evaluation) on ``LatencyCartPole-v1`` (CartPole + a 4 ms ``time.sleep`` per
step: ``a2cper_dist/research/latency_env.py``), with a replay ratio low enough that the learner
is never the limit. Per point: start-up (from ``RayBackend(...)`` to every worker's first step),
env steps/s over ``--seconds`` after a warm-up, beside N times the 1-worker rate of the same
command (or, for a wide point, its env copies times the 1-worker rate per copy), the CPU each
process used per env step (/proc), the learner's busy share, the weights' adoption lag
(publication to a worker acting with it), then each worker's CPU and memory while idle (its
budget set to 0). ``--wide WxE`` points run W workers of E async env copies each
(``worker.vector_env=async``). ``--rllib 1,4,16`` adds the peer: RLlib's DQN with that many env runners of 4
copies each on the same env, its learner kept as far from the limit (``bench/peers/rllib_dqn.py throughput``),
beside our point with as many workers. ``ray[rllib]`` pins an older gymnasium (1.2.2 at Ray 2.61, without
Taxi-v4), so the peer runs in a venv of its own: ``--rllib-python .rllib-venv/bin/python`` (bench/README.md). JSON to
bench/results/scaling-<timestamp>.json; ``--plot`` draws docs/img/scaling.png. See bench/README.md and
docs/scaling.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from a2cper_dist import config as config_mod
from a2cper_dist.research import latency_env

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
ENV = f"a2cper_dist.research.latency_env:{latency_env.ENV_ID}"
TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
NODE_IP = "127.0.0.2"
WARMUP_S = 4.0
IDLE_S = 3.0
STARTUP_TIMEOUT_S = 600.0
"""32 workers importing torch on a loaded 2-core machine may take minutes: the runtime's 180 s would fail them."""

BASE = ["run.total_env_steps=1000000000", "run.early_stop=false", "checkpoint.every_seconds=0",
        "learner.compile=eager", "learner.replay_ratio=0.005", "learner.batches_per_call=1",
        "learner.publish_every=1", "replay.min_size=1000", "replay.capacity=100000"]
"""The learner not the limit: one update per 200 env steps, and weights published after each update
(so even one worker sees a publication every second or so, for the adoption lag)."""


# -- /proc ----------------------------------------------------------------------------------------------


def stat_cpu(stat: str) -> float:
    """User + system CPU seconds in the text of a ``/proc/.../stat`` file (a process's or a thread's)."""
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of ``pid`` (0.0 if it is gone)."""
    try:
        return stat_cpu(Path(f"/proc/{pid}/stat").read_text())
    except OSError:
        return 0.0


def nice(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])
    except OSError:
        return None


def memory_mb(pid: int) -> tuple[float, float]:
    """(RSS, PSS) in MB: PSS shares each shared page among the processes that map it."""
    rss = pss = 0.0
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Rss:"):
                rss = int(line.split()[1]) / 1024
            elif line.startswith("Pss:"):
                pss = int(line.split()[1]) / 1024
    except OSError:
        pass
    return rss, pss


def descendants(pids: list[int]) -> list[int]:
    """Every process below ``pids`` (a worker's async env copies and their forkserver)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], list(pids)
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def machine_busy() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot (/proc/stat): other users' load shows here."""
    parts = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = parts[3] + parts[4]
    return (sum(parts) - idle) / TICK, sum(parts) / TICK


def ray_processes() -> dict[str, list[int]]:
    """This embedded cluster's own processes (raylet, gcs_server, the rest), from Ray's node object."""
    import ray

    node = ray._private.worker._global_node
    assert node is not None, "ray.init has not run in this process"
    out: dict[str, list[int]] = {}
    for kind, infos in node.all_processes.items():
        name = "raylet" if kind == "raylet" else "gcs" if kind == "gcs_server" else "ray_other"
        out.setdefault(name, []).extend(int(i.process.pid) for i in infos if i.process is not None)
    return out


# -- one point ------------------------------------------------------------------------------------------


def percentiles(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"count": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    v = np.asarray(values) * 1e3
    return {"count": len(values), "p50_ms": round(float(np.percentile(v, 50)), 2),
            "p99_ms": round(float(np.percentile(v, 99)), 2), "max_ms": round(float(v.max()), 2)}


def run_point(workers: int, envs: int, vector_env: str, seconds: float, extra: list[str],
              measure: bool = True) -> dict[str, Any]:
    """One fresh cluster, ``workers`` x ``envs`` env copies; see the module docstring."""
    import ray

    from a2cper_dist.runtime import actors, backends
    from a2cper_dist.runtime.backends import RayBackend, startup_concurrency

    backends.STARTUP_TIMEOUT_S = STARTUP_TIMEOUT_S
    from a2cper_dist.runtime.envs import check_env

    cfg = config_mod.load(None, [*BASE, f"run.env_id={ENV}", f"worker.num_workers={workers}",
                                 f"worker.envs_per_worker={envs}", f"worker.vector_env={vector_env}", *extra])
    info = check_env(cfg.run.env_id, cfg.env)
    t0 = time.time()
    backend = RayBackend(cfg, info, None, NODE_IP)
    point: dict[str, Any] = {"workers": workers, "envs_per_worker": envs, "vector_env": vector_env,
                             "workers_per_process": cfg.worker.workers_per_process, "processes": len(backend.shells),
                             "env_copies": workers * envs,
                             "startup_concurrency": startup_concurrency(cfg) or os.cpu_count(),
                             "actors_ready_s": round(time.time() - t0, 2)}
    try:
        snap = backend.poll()
        while not all(s.first_step_at for s in snap.workers):
            if time.time() - t0 > STARTUP_TIMEOUT_S:
                raise RuntimeError(f"workers did not start within {STARTUP_TIMEOUT_S:.0f} s")
            backend.advance()
            snap = backend.poll()
        point["startup_s"] = round(max(s.first_step_at for s in snap.workers) - t0, 2)
        if not measure:
            return point
        pids = {"driver": [os.getpid()], "learner": [ray.get(backend.learner.pid.remote())],
                "replay": ray.get([r.pid.remote() for r in backend.replays]),
                "worker": ray.get([w.pid.remote() for w in backend.shells]), **ray_processes()}
        pids["env_subprocesses"] = descendants(pids["worker"])
        point["worker_nice"] = nice(pids["worker"][0])
        seen: dict[int, int] = {}
        lags: list[float] = []

        def take(snap: Any) -> None:
            for i, s in enumerate(snap.workers):
                for version, lag in s.adoptions:
                    if version > seen.get(i, -1):
                        if i in seen:  # a worker's first weights were published before it started
                            lags.append(lag)
                        seen[i] = version

        end = time.time() + WARMUP_S
        while time.time() < end:
            backend.advance()
            take(backend.poll())
        snap = backend.poll()
        take(snap)
        cpu0 = {k: sum(cpu_seconds(p) for p in v) for k, v in pids.items()}
        shard0 = [cpu_seconds(p) for p in pids["replay"]]
        busy0, total0 = machine_busy()
        steps0, t_start = sum(s.env_steps for s in snap.workers), time.time()
        learn0 = snap.learner
        per0 = [s.env_steps for s in snap.workers]
        lags.clear()
        end = t_start + seconds
        while time.time() < end:
            backend.advance()
            snap = backend.poll()
            take(snap)
        t_end = time.time()
        cpu1 = {k: sum(cpu_seconds(p) for p in v) for k, v in pids.items()}
        shard1 = [cpu_seconds(p) for p in pids["replay"]]
        busy1, total1 = machine_busy()
        dt, steps = t_end - t_start, sum(s.env_steps for s in snap.workers) - steps0
        per_worker = [(s.env_steps - a) / dt for s, a in zip(snap.workers, per0)]
        learn1 = snap.learner
        published = learn1["weights_version"] - learn0["weights_version"]
        point.update({
            "seconds": round(dt, 2), "env_steps": steps, "env_steps_per_second": round(steps / dt, 1),
            "worker_env_steps_per_second": {"min": round(min(per_worker), 1), "max": round(max(per_worker), 1),
                                            "mean": round(float(np.mean(per_worker)), 1)},
            "cpu_us_per_env_step": {k: round(1e6 * (cpu1[k] - cpu0[k]) / max(steps, 1), 1) for k in pids},
            "cpu_cores": {k: round((cpu1[k] - cpu0[k]) / dt, 3) for k in pids},
            "replay_shards": len(pids["replay"]),
            "replay_cpu_cores_per_shard": [round((b - a) / dt, 3) for a, b in zip(shard0, shard1)],
            "replay_inserted_per_shard": snap.replay.get("inserted_per_shard", [snap.replay.get("inserted")]),
            "replay_sample_waits": snap.replay.get("sample_waits"),
            "machine_cpu_busy_cores": round((busy1 - busy0) / dt, 2),
            "machine_cores": round((total1 - total0) / dt, 2),
            "learner_updates_per_second": round((learn1["updates"] - learn0["updates"]) / dt, 1),
            "learner_busy_fraction": round((learn1["busy_seconds"] - learn0["busy_seconds"]) / dt, 3),
            "publications": published,
            "adoption_lag": percentiles(lags),
            "adoptions_per_publication": round(len(lags) / max(published, 1), 2),
            "replay_insert_waits": snap.replay.get("insert_waits"),
        })
        for _ in range(10):  # large weights: two callers of one version get the same object (one put), not copies
            refs = ray.get([backend.learner.newer_weights_ref.remote(-1) for _ in range(2)])
            a, b = (actors.resolve(r[0]) for r in refs)
            if a.version == b.version:
                break
        point["weights_bytes"] = actors.weights_nbytes(a)
        by_ref = isinstance(refs[0][0], ray.ObjectRef)
        point["weights_transport"] = "one put, a ref per reply" if by_ref else "inline in each reply"
        point["same_object_for_every_caller"] = refs[0][0].hex() == refs[1][0].hex() if by_ref else None
        ray.get([w.set_budget.remote(0, None, slot) for w, slot in zip(backend.workers, backend.slots)])
        time.sleep(1.0)
        idle0 = {p: cpu_seconds(p) for p in pids["worker"]}
        time.sleep(IDLE_S)
        idle = [(cpu_seconds(p) - idle0[p]) / IDLE_S for p in pids["worker"]]
        mem = [memory_mb(p) for p in pids["worker"]]
        env_mem = [memory_mb(p) for p in pids["env_subprocesses"]]
        point.update({  # per worker: a process's share when several workers share it (worker.workers_per_process)
            "worker_idle_cpu_cores": round(sum(idle) / workers, 4),
            "worker_rss_mb": round(sum(m[0] for m in mem) / workers, 1),
            "worker_pss_mb": round(sum(m[1] for m in mem) / workers, 1),
            "env_subprocess_pss_mb_per_worker": round(sum(m[1] for m in env_mem) / workers, 1),
        })
        return point
    finally:
        backend.stop()


# -- the sweep ------------------------------------------------------------------------------------------


def run_rllib(runners: int, seconds: float, python: str = sys.executable) -> dict[str, Any]:
    """The peer's throughput with ``runners`` env runners, in a subprocess of ``python`` (it starts its own Ray)."""
    import subprocess

    cmd = [python, str(BENCH_DIR / "peers" / "rllib_dqn.py"), "throughput", "--runners", str(runners),
           "--seconds", str(seconds)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=STARTUP_TIMEOUT_S + 10 * seconds)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode or not lines:
        raise RuntimeError(f"rllib peer exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(lines[-1])


def peer_table(points: list[dict[str, Any]], peers: list[dict[str, Any]]) -> str:
    """RLlib's env steps/s at N env runners beside ours at N workers (4 env copies each on both sides)."""
    ours = {p["workers"]: p["env_steps_per_second"] for p in points
            if p["vector_env"] == "sync" and "env_steps_per_second" in p and not p.get("repeat")}
    lines = ["| N | ours: env steps/s (N workers) | RLlib DQN: env steps/s (N env runners) | ours / RLlib | "
             "RLlib start-up s |", "|---|---|---|---|---|"]
    for q in peers:
        n = q["runners"]
        if "error" in q:
            lines.append(f"| {n} | {ours.get(n, 0):,.0f} | failed: {q['error']} | | |")
            continue
        mine = ours.get(n)
        ratio = f"{mine / q['env_steps_per_s']:.2f}x" if mine and q["env_steps_per_s"] else ""
        lines.append(f"| {n} | {f'{mine:,.0f}' if mine else 'not run'} | {q['env_steps_per_s']:,.0f} | {ratio} | "
                     f"{q['startup_s']} |")
    return "\n".join(lines)


def linear_refs(points: list[dict[str, Any]]) -> None:
    """Each point's reference: linear scaling from the 1-worker point of the same command, per stream of waits.

    A sync worker steps its copies in turn (one 4 ms wait after another): it is one stream, whatever its width.
    An async worker's copies wait at the same time: each copy is a stream. Reference = streams x the 1-worker rate.
    """
    ones = [p["env_steps_per_second"] for p in points
            if p["workers"] == 1 and p["vector_env"] == "sync" and "env_steps_per_second" in p]
    if not ones:
        return
    one = float(np.mean(ones))  # the 1-worker point runs first and again last: the machine's drift shows between them
    for p in points:
        if "env_steps_per_second" in p:
            p["streams"] = p["workers"] if p["vector_env"] == "sync" else p["env_copies"]
            p["linear_env_steps_per_second"] = round(one * p["streams"], 1)
            p["share_of_linear"] = round(p["env_steps_per_second"] / p["linear_env_steps_per_second"], 3)


def table(points: list[dict[str, Any]]) -> str:
    head = ("| workers x envs | vector env | start-up s | env steps/s | linear | share | worker µs/step | "
            "replay µs/step | learner µs/step | driver µs/step | raylet+gcs µs/step | env procs µs/step | "
            "learner busy | machine busy cores | adoption p50 / p99 / max ms | idle CPU/worker | PSS MB/worker |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for p in points:
        if "error" in p:
            lines.append(f"| {p['workers']} x {p['envs_per_worker']} | {p['vector_env']} | failed: {p['error']} |"
                         + " |" * 14)
            continue
        if "env_steps_per_second" not in p:
            lines.append(f"| {p['workers']} x {p['envs_per_worker']} | {p['vector_env']} | {p['startup_s']} "
                         f"(concurrency {p['startup_concurrency']}) |" + " |" * 14)
            continue
        c, lag = p["cpu_us_per_env_step"], p["adoption_lag"]
        shared = f", {p['workers_per_process']}/process" if p.get("workers_per_process", 1) > 1 else ""
        shared += f", {p['replay_shards']} replay shards" if p.get("replay_shards", 1) > 1 else ""
        lines.append(
            f"| {p['workers']} x {p['envs_per_worker']}{shared}{' (again)' if p.get('repeat') else ''} | "
            f"{p['vector_env']} | "
            f"{p['startup_s']} | {p['env_steps_per_second']:,.0f} | {p.get('linear_env_steps_per_second', 0):,.0f} | "
            f"{100 * p.get('share_of_linear', 0):.0f}% | {c['worker']:.0f} | {c['replay']:.0f} | {c['learner']:.0f} | "
            f"{c['driver']:.0f} | {c.get('raylet', 0) + c.get('gcs', 0):.0f} | {c.get('env_subprocesses', 0):.0f} | "
            f"{100 * p['learner_busy_fraction']:.0f}% | {p['machine_cpu_busy_cores']:.2f} | "
            f"{lag['p50_ms']} / {lag['p99_ms']} / {lag['max_ms']} | "
            f"{p['worker_idle_cpu_cores']:.3f} | {p['worker_pss_mb']:.0f} |")
    return "\n".join(lines)


def plot(points: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    narrow = [p for p in points if p["vector_env"] == "sync" and "linear_env_steps_per_second" in p
              and not p.get("repeat") and p.get("workers_per_process", 1) == 1]
    shared = [p for p in points if p["vector_env"] == "sync" and "linear_env_steps_per_second" in p
              and p.get("workers_per_process", 1) > 1]
    wide = [p for p in points if p["vector_env"] == "async" and "linear_env_steps_per_second" in p]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ns = [p["streams"] for p in narrow]
    ax.plot(ns, [p["linear_env_steps_per_second"] for p in narrow], "k--", label="linear (N x the 1-worker rate)")
    ax.plot(ns, [p["env_steps_per_second"] for p in narrow], "o-", label="N workers x 4 sync envs")
    for k in sorted({p["workers_per_process"] for p in shared}):
        mine = [p for p in shared if p["workers_per_process"] == k]
        ax.plot([p["streams"] for p in mine], [p["env_steps_per_second"] for p in mine], "^-",
                label=f"the same, {k} workers per process")
    for p in wide:
        ax.plot([p["streams"]], [p["env_steps_per_second"]], "s", color="C1")
        ax.annotate(f"{p['workers']}x{p['envs_per_worker']} async", (p["streams"], p["env_steps_per_second"]),
                    textcoords="offset points", xytext=(4, -12), fontsize=8)
    if wide:
        ax.plot([], [], "s", color="C1", label="W workers x E async envs (W*E streams)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log", base=2)
    ax.set_xlabel("streams of 4 ms waits: sync workers, or async env copies")
    ax.set_ylabel("env steps / s")
    ax.set_title("LatencyCartPole-v1 on a shared 2-core machine")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_wide(text: str) -> list[tuple[int, int]]:
    out = []
    for part in filter(None, text.split(",")):
        w, sep, e = part.partition("x")
        if not sep or not w.isdigit() or not e.isdigit() or int(w) < 1 or int(e) < 1:
            raise ValueError(f"--wide {part!r}: expected WxE, e.g. 1x8")
        out.append((int(w), int(e)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", default="1,2,4,8,16,32", help="worker counts of the narrow sweep (4 sync envs each)")
    ap.add_argument("--per-process", default="",
                    help="worker.workers_per_process values of the narrow sweep (e.g. 1,4: each worker count with "
                         "one process per worker, then with 4 workers per process; the 1-worker point runs once); "
                         "empty: the config's")
    ap.add_argument("--wide", default="1x8,1x32,4x8", help="WxE points: W workers of E async env copies")
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per point (after 4 s of warm-up)")
    ap.add_argument("--startup", default="2,16", help="worker counts also started with every process at once "
                    "(worker.startup_concurrency = N + 2) beside Ray's default (the core count); empty: none")
    ap.add_argument("--no-startup", action="store_true", help="skip the start-up comparison")
    ap.add_argument("--rllib", default="", help="env-runner counts of the RLlib DQN peer, run after our points "
                    "(e.g. 1,4,16); empty: no peer")
    ap.add_argument("--rllib-python", default=sys.executable,
                    help="the interpreter of a venv with ray[rllib] and this package (default: this one)")
    ap.add_argument("--set", action="append", default=[], help="extra config overrides for every point")
    ap.add_argument("--shards", default="", help="replay.shards values, e.g. 1,2: each narrow point once per value "
                    "(where it divides the workers), the replay's CPU per shard beside one replay's")
    ap.add_argument("--worker-niceness", type=int, default=None,
                    help="nice value of Ray's worker processes (Ray's default: 15, so on a machine others load, the "
                         "actors get CPU only after every nice-0 process; 0 competes evenly)")
    ap.add_argument("--merge", type=Path, default=None,
                    help="points already measured by an interrupted run of this sweep (its printed JSON lines) to "
                         "put before this run's; the 1-worker reference then spans both runs")
    ap.add_argument("--out", type=Path, default=None, help="JSON (default bench/results/scaling-<timestamp>.json)")
    ap.add_argument("--plot", type=Path, default=None, help="PNG of the sweep (e.g. docs/img/scaling.png)")
    args = ap.parse_args(argv)
    try:
        narrow = [int(x) for x in args.workers.split(",") if x]
        wide = parse_wide(args.wide)
        startup = [] if args.no_startup else [int(x) for x in args.startup.split(",") if x]
        rllib = [int(x) for x in args.rllib.split(",") if x]
        per_process = [int(x) for x in args.per_process.split(",") if x]
        shard_counts = [int(x) for x in args.shards.split(",") if x]
        if any(n < 1 for n in narrow + startup + rllib + per_process + shard_counts) or args.seconds <= 0:
            raise ValueError("worker counts and --per-process values must be >= 1 and --seconds > 0")
        config_mod.load(None, args.set)
    except (ValueError, config_mod.ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.worker_niceness is not None:
        os.environ["RAY_worker_niceness"] = str(args.worker_niceness)  # read by the raylet that ray.init starts
    points: list[dict[str, Any]] = []
    if args.merge:
        points = [{**json.loads(line), "merged_from": args.merge.name} for line in args.merge.read_text().splitlines()
                  if line.startswith("{")]
    started = time.time()
    plan: list[tuple[int, int, str, float, list[str], bool, dict[str, Any]]]
    plan = [(n, 4, "sync", args.seconds, [*args.set, f"worker.workers_per_process={k}"], True,
             {"workers_per_process": k}) for k in per_process for n in narrow if k == 1 or n > 1]
    if not per_process:
        plan = [(n, 4, "sync", args.seconds, args.set, True, {}) for n in narrow]
    if shard_counts:
        plan = [(n, e, mode, secs, [*extra, f"replay.shards={k}"], m, {**tags, "replay_shards": k})
                for k in shard_counts for n, e, mode, secs, extra, m, tags in plan if n % k == 0]
    plan += [(w, e, "async", args.seconds, args.set, True, {}) for w, e in wide]
    if 1 in narrow or any(p["workers"] == 1 and p["vector_env"] == "sync" for p in points):
        plan.append((1, 4, "sync", args.seconds, args.set, True, {"repeat": True}))
    plan += [(n, 4, "sync", 0, [*args.set, f"worker.startup_concurrency={n + 2}"], False, {}) for n in startup]
    for workers, envs, mode, seconds, extra, measure, tags in plan:
        try:
            point = {**run_point(workers, envs, mode, seconds, extra, measure), **tags}
        except Exception as exc:  # one point's failure (a start-up past the timeout) must not lose the others
            point = {"workers": workers, "envs_per_worker": envs, "vector_env": mode, "error": f"{type(exc).__name__}: "
                     f"{str(exc)[:300]}", **tags}
        points.append(point)
        print(json.dumps(point), flush=True)
    peers: list[dict[str, Any]] = []
    for runners in rllib:
        try:
            peer = run_rllib(runners, args.seconds, args.rllib_python)
        except Exception as exc:  # the peer failing (not installed, a start-up past the timeout) keeps our points
            peer = {"runners": runners, "error": f"{type(exc).__name__}: {str(exc)[:300]}"}
        peers.append(peer)
        print(json.dumps(peer), flush=True)
    linear_refs(points)
    print(table(points))
    if peers:
        print(peer_table(points, peers))
    out = args.out or BENCH_DIR / "results" / f"scaling-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"env": ENV, "step_seconds": latency_env.STEP_SECONDS, "base_overrides": BASE, "extra": args.set,
            "cpu_count": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
            "ray": __import__("ray").__version__, "wall_seconds": round(time.time() - started, 1),
            "worker_niceness": os.environ.get("RAY_worker_niceness", "15 (Ray's default)"),
            "note": "shared 2-core machine: other users' load shows in machine_cpu_busy_cores; compare ratios"}
    out.write_text(json.dumps({"meta": meta, "points": points, "rllib": peers}, indent=1) + "\n")
    print(f"wrote {out}")
    if args.plot:
        plot(points, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
