"""The compose stack, built and run for real (issue 12): docker-compose.yml + docker-compose.offline.yml.

One test, in the order of the issue: (1) build the images (offline: debootstrap base, local wheels,
Prometheus from Debian's package) and bring up ray-head, two ray-workers, the trainer and
Prometheus; (2) train CartPole-v1 to solved with env workers on both worker containers; (3) ask
Prometheus' API for the run's and Ray's metrics; (4) published ports on 127.0.0.1 only, a Ray
client without the token refused; (5) docker kill a worker mid-run; (6) partition a worker from
the network for longer than the health timeout; (7) docker compose stop trainer -> 143 and a
checkpoint, then --resume; (8) a tiny search with ``python -m a2cper_dist.tune --address`` (issue 22):
its trials' runs on the cluster's nodes, their files in the ``runs`` volume that every node mounts;
(9) everything removed, also on failure (the fixture's teardown).

Docker's layer cache is kept between runs: the base image, the build stage and the last image stay tagged
``a2cper-ci-cache:base``, ``:build`` and ``:image`` (about 3 GB), so a later run rebuilds only the layers
whose inputs changed (the package, usually: 27 to 88 s against 173 s cold, at a load average of 20-40).
A2CPER_DOCKER_CACHE=0 builds everything cold and keeps nothing; ``docker rmi`` of the three tags frees the disk.

Skipped where no Docker daemon answers; required (fails instead) when A2CPER_REQUIRE_DOCKER=1.
Traffic goes only to 127.0.0.1 (the published ports) and into the containers this test started
(docker exec). Every wait is bounded. Timings are printed and, with A2CPER_DOCKER_REPORT=PATH,
written there as JSON.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

import pytest

pytestmark = [pytest.mark.docker, pytest.mark.timeout(1500)]

ROOT = Path(__file__).resolve().parents[2]
REQUIRED = os.environ.get("A2CPER_REQUIRE_DOCKER") == "1"
WORKERS = 4                 # env-worker actors, 2 per ray-worker container
# worker.unhealthy_after_s of the chaos run: it also bounds how long a restarting worker may fail
# before it is retired, and Ray takes ~30 s to declare a killed container's node dead.
UNHEALTHY_S = 40  # a restart after a node loss (detection + a new worker process) took 25-60 s on a busy 2-core host
PARTITION_S = UNHEALTHY_S + 10
RUNS = "/app/runs"
KEEP_CACHE = os.environ.get("A2CPER_DOCKER_CACHE", "1") != "0"
CACHE = "a2cper-ci-cache"  # its tags hold the layers a later run reuses (see the module's docstring)

# Run inside the head container (docker exec): alive nodes (id -> IP) and alive actors (class, node id).
SHELLS = ("LearnerShell", "ReplayShell", "EnvWorkerShell")
RAY_STATE = r"""
import json, ray
ray.init(address="auto", logging_level="error", log_to_driver=False)
from ray._private import state
nodes = {n["NodeID"]: n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]}
actors = [(a["ActorClassName"], a["Address"]["NodeID"]) for a in state.actors().values() if a["State"] == "ALIVE"]
print("STATE" + json.dumps({"nodes": nodes, "actors": actors}))
"""


def unavailable(why: str) -> None:
    if REQUIRED:
        pytest.fail(f"{why} (A2CPER_REQUIRE_DOCKER=1)")
    pytest.skip(f"{why}; set A2CPER_REQUIRE_DOCKER=1 to fail instead")


def sh(args: list[str], timeout: float = 120, check: bool = True, env: dict | None = None,
       input: str | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env, input=input, cwd=ROOT)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(args)} -> {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def compose_tool() -> list[str] | None:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True, timeout=30).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


def wait_for(what: str, check, timeout: float, interval: float = 1.0):
    """Calls check() until it returns something truthy, at most timeout seconds."""
    deadline = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < deadline:
        try:
            last = check()
        except (OSError, ValueError, AssertionError, subprocess.SubprocessError) as exc:
            last = exc
        else:
            if last:
                return last
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} (last: {last!r})")


def http_get(url: str, timeout: float = 5) -> str:
    assert url.startswith("http://127.0.0.1:"), url  # loopback only
    with urllib.request.urlopen(url, timeout=timeout) as resp:
        return resp.read().decode()


class Stack:
    def __init__(self, tool: list[str]) -> None:
        self.id = f"a2cpert{os.getpid()}"
        self.tool = tool
        self.metrics_port, self.prom_port = free_port(), free_port()
        self.token = secrets.token_hex(32)
        self.env = {**os.environ,
                    "COMPOSE_PROJECT_NAME": self.id,
                    "RAY_AUTH_TOKEN": self.token,
                    "A2CPER_IMAGE": f"a2cper-dist:{self.id}",
                    "PROMETHEUS_IMAGE": f"a2cper-prometheus:{self.id}",
                    "A2CPER_BASE_IMAGE": os.environ.get("A2CPER_DOCKER_BASE_IMAGE",
                                                        f"{CACHE}:base" if KEEP_CACHE else f"a2cper-base:{self.id}"),
                    "A2CPER_METRICS_HOST_PORT": str(self.metrics_port),
                    "PROMETHEUS_HOST_PORT": str(self.prom_port),
                    "GRAFANA_HOST_PORT": str(free_port()),
                    "A2CPER_WORKERS": str(WORKERS),
                    "A2CPER_EXTRA_ARGS": ""}
        self.timings: dict[str, Any] = {}
        self.images_before = set(self.docker("images", "-aq", "--no-trunc").stdout.split())
        self.cache_before = self.cached_images()

    def cached_images(self) -> set[str]:
        """The images (with their parents) behind the cache tags: what the cleanup keeps."""
        if not KEEP_CACHE:
            return set()
        ids = set()
        for tag in ("base", "build", "image"):
            got = self.docker("image", "inspect", "-f", "{{.Id}}", f"{CACHE}:{tag}", check=False)
            if got.returncode == 0:
                ids.add(got.stdout.strip())
                history = self.docker("history", "-q", "--no-trunc", f"{CACHE}:{tag}", check=False).stdout.split()
                ids |= {i for i in history if i.startswith("sha256:")}
        return ids

    def keep_cache(self) -> None:
        """Tags this run's build stage and image for the next run; drops the layers only the last run's had."""
        if not KEEP_CACHE:
            return
        self.docker("build", "-q", "--target", "build", "-f", "deploy/Dockerfile", "-t", f"{CACHE}:build",
                    "--build-arg", f"BASE_IMAGE={self.env['A2CPER_BASE_IMAGE']}", "--build-arg", "WHEELHOUSE=1", ".",
                    timeout=300)  # every layer from the compose build's cache: this only tags the stage
        self.docker("tag", self.env["A2CPER_IMAGE"], f"{CACHE}:image")
        stale = self.cache_before - self.cached_images()
        if stale:
            self.docker("rmi", *sorted(stale), check=False, timeout=300)

    def docker(self, *args: str, timeout: float = 120, check: bool = True, **kw) -> subprocess.CompletedProcess:
        return sh(["docker", *args], timeout=timeout, check=check, env=self.env, **kw)

    def compose(self, *args: str, timeout: float = 300, check: bool = True, **env) -> subprocess.CompletedProcess:
        return sh([*self.tool, "-f", "docker-compose.yml", "-f", "docker-compose.offline.yml", *args],
                  timeout=timeout, check=check, env={**self.env, **env})

    def containers(self, service: str) -> list[str]:
        return self.compose("ps", "-q", service).stdout.split()

    def inspect(self, cid: str) -> dict[str, Any]:
        return json.loads(self.docker("inspect", cid).stdout)[0]

    def ip(self, cid: str) -> str:
        nets = self.inspect(cid)["NetworkSettings"]["Networks"]
        return next(iter(nets.values()))["IPAddress"] if nets else ""

    def ray_state(self) -> dict[str, Any]:
        head = self.containers("ray-head")[0]
        out = self.docker("exec", "-i", head, "python", "-", input=RAY_STATE, timeout=60).stdout
        return json.loads(out.split("STATE", 1)[1])

    def metric(self, name: str) -> float:
        """Sum of a metric's samples on the trainer's endpoint (published on 127.0.0.1)."""
        text = http_get(f"http://127.0.0.1:{self.metrics_port}/metrics")
        values = [float(m.group(1)) for m in re.finditer(rf"^{name}(?:{{[^}}]*}})? (\S+)$", text, re.M)]
        if not values:
            raise ValueError(f"{name} not on the endpoint yet")
        return sum(values)

    def prom(self, query: str) -> list[dict[str, Any]]:
        url = f"http://127.0.0.1:{self.prom_port}/api/v1/query?" + urllib.parse.urlencode({"query": query})
        doc = json.loads(http_get(url))
        assert doc["status"] == "success", doc
        return doc["data"]["result"]

    def trainer_logs(self) -> str:
        return self.compose("logs", "--no-color", "trainer", check=False).stdout

    def resume(self, run: str, budget: int, tmp: Path) -> subprocess.CompletedProcess:
        """``launch --resume`` in a new trainer container; on failure the head's Ray logs are saved for the cause.

        In 3 of 5 resumes on 20 Dec (one of them CI's) the resumed learner was not running after the launcher's
        180 s: the head's raylet waited for ever to pull the learner's argument (its checkpoint, 233 KB, from the
        driver's node) while the replay's had arrived. The launcher now starts its actors once more when the
        cluster has room for them (``RayBackend``), which can take this step past 360 s.
        """
        cmd = ["run", "--rm", "--no-deps", "-T", "trainer", "python", "-m", "a2cper_dist.launch", "--address",
               "ray-head:6379", "--resume", run, "--metrics-port", "0", "--set", f"run.total_env_steps={budget}"]
        proc = self.compose(*cmd, timeout=600, check=False, A2CPER_EXTRA_ARGS="")
        if proc.returncode != 0:
            head = self.containers("ray-head")[0]
            logs = self.docker("exec", head, "sh", "-c", "tail -n 300 /tmp/ray/session_latest/logs/raylet.out; "
                               "tail -n 100 /tmp/ray/session_latest/logs/gcs_server.out", check=False, timeout=60)
            (tmp / "head-ray-logs.txt").write_text(logs.stdout + logs.stderr)
            self.timings["head_ray_logs"] = str(tmp / "head-ray-logs.txt")
        self.timings["resume_started_twice"] = "starting them once more" in proc.stdout
        return proc

    def copy_out(self, cid: str, path: str, dest: Path) -> Path:
        self.docker("cp", f"{cid}:{path}", str(dest))
        return dest

    def cleanup(self) -> list[str]:
        """Removes what the test made; returns what is still there."""
        self.compose("down", "-v", "--remove-orphans", "-t", "5", timeout=180, check=False)
        label = f"label=com.docker.compose.project={self.id}"
        for cid in self.docker("ps", "-aq", "--filter", label, check=False).stdout.split():
            self.docker("rm", "-f", "-v", cid, check=False)
        tags = [self.env["A2CPER_IMAGE"], self.env["PROMETHEUS_IMAGE"]]
        if "A2CPER_DOCKER_BASE_IMAGE" not in os.environ and not KEEP_CACHE:
            tags.append(self.env["A2CPER_BASE_IMAGE"])  # the tarball stays cached; the image goes
        self.docker("rmi", "-f", *tags, check=False)  # only untags an image that a cache tag still holds
        keep = self.cached_images()
        new = set(self.docker("images", "-aq", "--no-trunc", check=False).stdout.split()) - self.images_before - keep
        if new:  # the build stages' intermediate images
            self.docker("rmi", "-f", *sorted(new), check=False, timeout=300)
        left = [f"container {c}" for c in self.docker("ps", "-aq", "--filter", label, check=False).stdout.split()]
        networks = self.docker("network", "ls", "-q", "--filter", label, check=False).stdout.split()
        volumes = self.docker("volume", "ls", "-q", "--filter", label, check=False).stdout.split()
        left += [f"network {n}" for n in networks] + [f"volume {v}" for v in volumes]
        still = set(self.docker("images", "-aq", "--no-trunc", check=False).stdout.split()) - self.images_before - keep
        left += [f"image {i}" for i in sorted(still)]
        return left


@pytest.fixture
def stack():
    if shutil.which("docker") is None:
        unavailable("no docker client on PATH")
    try:
        info = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True,
                              timeout=30)
    except subprocess.TimeoutExpired:
        info = None
    if info is None or info.returncode != 0 or not info.stdout.strip():
        unavailable("no Docker daemon answers")
    tool = compose_tool()
    if tool is None:
        unavailable("neither `docker compose` nor docker-compose is installed")
    if "A2CPER_DOCKER_BASE_IMAGE" not in os.environ and (os.geteuid() != 0 or shutil.which("debootstrap") is None):
        unavailable("the offline base image needs root and debootstrap (or set A2CPER_DOCKER_BASE_IMAGE)")
    s = Stack(tool)
    try:
        yield s
    finally:
        print("timings:", json.dumps(s.timings))
        if os.environ.get("A2CPER_DOCKER_REPORT"):
            Path(os.environ["A2CPER_DOCKER_REPORT"]).write_text(json.dumps(s.timings, indent=2))
        left = s.cleanup()
        assert not left, f"left behind: {left}"


def timed(stack: Stack, key: str, fn):
    t = time.monotonic()
    out = fn()
    stack.timings[key] = round(time.monotonic() - t, 1)
    return out


def test_compose_stack(stack: Stack, tmp_path: Path):
    s = stack
    # ---- 1. build, and bring the stack up
    prep = timed(s, "prepare_s", lambda: sh(["deploy/offline/prepare.sh"], timeout=600, env=s.env))
    s.timings["base_image_from_cache"] = "from the cache" in prep.stdout
    s.timings["layers_from_the_last_run"] = bool(s.cache_before)
    timed(s, "build_s", lambda: s.compose("build", timeout=900))
    timed(s, "build_cached_s", lambda: s.compose("build", timeout=300))
    s.keep_cache()
    size = s.docker("image", "inspect", "-f", "{{.Size}}", s.env["A2CPER_IMAGE"]).stdout.strip()
    s.timings["image_mb"] = round(int(size) / 1e6)

    t_up = time.monotonic()
    s.compose("up", "-d", "--scale", "ray-worker=2", "ray-head", "ray-worker", "prometheus")
    workers = s.containers("ray-worker")
    assert len(workers) == 2, workers
    wait_for("3 Ray nodes (head + 2 workers)", lambda: len(s.ray_state()["nodes"]) == 3, 120, 3)

    # ---- 2. CartPole-v1 to solved, env workers on both worker containers
    s.compose("up", "-d", "trainer", A2CPER_RUN_NAME="solve")
    wait_for("the first env step", lambda: s.metric("a2cper_env_steps_total") > 0, 240, 0.5)
    s.timings["up_to_first_env_step_s"] = round(time.monotonic() - t_up, 1)
    trainer = s.containers("trainer")[0]
    assert wait_for("the solve run to end", lambda: s.inspect(trainer)["State"]["Status"] == "exited", 360, 2)
    logs = s.trainer_logs()
    assert s.inspect(trainer)["State"]["ExitCode"] == 0, logs[-3000:]
    summary = json.loads(s.copy_out(trainer, f"{RUNS}/solve/summary.json", tmp_path / "solve.json").read_text())
    assert summary["solved"], summary
    s.timings["solved_at_s"] = round(summary["solved_at_seconds"], 1)
    s.timings["solved_at_env_steps"] = summary["solved_at_env_steps"]
    state = s.ray_state()
    ip_of = state["nodes"]
    worker_ips = {s.ip(c) for c in workers}
    head_ip = s.ip(s.containers("ray-head")[0])
    placed = {ip_of.get(n) for n in summary["placement"]["workers"]}
    assert placed == worker_ips, f"env workers on {placed}, worker containers are {worker_ips}"
    assert ip_of.get(summary["placement"]["learner"]) == head_ip
    assert ip_of.get(summary["placement"]["replay"]) == head_ip

    # ---- 3. Prometheus has the run's metrics and the Ray nodes'
    steps = s.prom("max_over_time(a2cper_env_steps_total[30m])")
    assert steps and float(steps[0]["value"][1]) > 0, steps
    wanted = {("ray-head", "ray-head:8080")} | {("ray-worker", f"{ip}:8080") for ip in worker_ips}

    def ray_node_series():
        r = s.prom('count by (job, instance) ({__name__=~"ray_node_.*", job=~"ray-.*"})')
        return r if {(x["metric"]["job"], x["metric"]["instance"]) for x in r} >= wanted else None

    ray_jobs = wait_for("Ray node metrics from the head and both workers", ray_node_series, 60, 3)
    assert len(ray_jobs) >= 3

    # ---- 4. published ports on 127.0.0.1 only; a Ray client without the token refused
    published = 0
    for cid in s.compose("ps", "-q").stdout.split():
        for port, binds in (s.inspect(cid)["NetworkSettings"]["Ports"] or {}).items():
            for b in binds or []:
                published += 1
                assert b["HostIp"] == "127.0.0.1", f"{cid[:12]} publishes {port} on {b}"
    assert published >= 1, "Prometheus publishes its port"  # the trainer has exited; checked below when running
    head = s.containers("ray-head")[0]
    ok = s.docker("exec", head, "ray", "status", "--address", "ray-head:6379", timeout=60, check=False)
    assert ok.returncode == 0, ok.stderr[-2000:]
    for env in (["-e", f"RAY_AUTH_TOKEN={secrets.token_hex(32)}"],
                ["-e", "RAY_AUTH_MODE=disabled", "-e", "RAY_AUTH_TOKEN="]):
        bad = s.docker("exec", *env, head, "ray", "status", "--address", "ray-head:6379", timeout=60, check=False)
        assert bad.returncode != 0 and "InvalidAuthToken" in bad.stdout + bad.stderr, (env, bad.stdout, bad.stderr)

    # ---- 5. node loss: docker kill one ray-worker mid-run
    extra = (f"--no-early-stop --total-env-steps 1000000 --set worker.unhealthy_after_s={UNHEALTHY_S}")
    s.compose("up", "-d", "trainer", A2CPER_RUN_NAME="chaos", A2CPER_EXTRA_ARGS=extra)
    trainer = s.containers("trainer")[0]
    for port, binds in s.inspect(trainer)["NetworkSettings"]["Ports"].items():
        assert binds and all(b["HostIp"] == "127.0.0.1" for b in binds), (port, binds)
    wait_for("1,500 env steps", lambda: s.metric("a2cper_env_steps_total") >= 1500, 240, 1)
    state = s.ray_state()
    hosts = {state["nodes"].get(n) for cls, n in state["actors"] if cls == "EnvWorkerShell"}
    victim = next(c for c in workers if s.ip(c) in hosts)  # a worker container with env workers on it
    survivor = next(c for c in workers if c != victim)
    lost = sum(state["nodes"].get(n) == s.ip(victim) for cls, n in state["actors"] if cls == "EnvWorkerShell")
    survivor_ip = s.ip(survivor)
    s.docker("kill", victim)
    t_kill = time.monotonic()
    wait_for(f"{lost} worker restarts", lambda: s.metric("a2cper_worker_restarts_total") >= lost, 180, 1)
    s.timings["kill_to_restarts_s"] = round(time.monotonic() - t_kill, 1)
    before = s.metric("a2cper_env_steps_total")
    wait_for("env steps after the restarts", lambda: s.metric("a2cper_env_steps_total") > before + 500, 120, 1)
    state = s.ray_state()
    envs = [state["nodes"].get(n) for cls, n in state["actors"] if cls == "EnvWorkerShell"]
    assert envs == [survivor_ip] * WORKERS, f"env workers on {envs}; the surviving worker is {survivor_ip}"
    restarts_after_kill = s.metric("a2cper_worker_restarts_total")
    # The killed container comes back (docker start, whether or not its restart policy did already).
    s.docker("start", victim)
    wait_for("the killed worker to rejoin", lambda: len(s.ray_state()["nodes"]) == 4, 120, 3)  # + the trainer's node

    # ---- 6. a partition: the survivor (all env workers) off the network for longer than the health timeout
    network = next(iter(s.inspect(survivor)["NetworkSettings"]["Networks"]))
    reported = s.trainer_logs().count("not answering")  # the kill was reported too
    s.docker("network", "disconnect", network, survivor)
    try:
        time.sleep(PARTITION_S)
        during = s.metric("a2cper_env_steps_total")
    finally:
        s.docker("network", "connect", "--alias", "ray-worker", network, survivor)
    assert wait_for("the driver to report the unanswering workers",
                    lambda: s.trainer_logs().count("not answering") > reported, 30, 2)
    wait_for("env steps after the partition", lambda: s.metric("a2cper_env_steps_total") > during + 500, 180, 1)
    s.timings["partition_restarts"] = s.metric("a2cper_worker_restarts_total") - restarts_after_kill
    # Silent for longer than worker.unhealthy_after_s (and than Ray's ~30 s node-death timeout): restarted, and
    # the new incarnations counted once they answer.
    assert s.timings["partition_restarts"] >= 1, (s.timings, s.trainer_logs()[-3000:])
    assert s.inspect(trainer)["State"]["Status"] == "running", s.trainer_logs()[-3000:]

    # ---- 7. docker compose stop trainer: exit 143 and a checkpoint; --resume continues
    s.compose("stop", "trainer", timeout=120)
    assert s.inspect(trainer)["State"]["ExitCode"] == 143, s.trainer_logs()[-3000:]
    run = s.copy_out(trainer, f"{RUNS}/chaos", tmp_path / "chaos")
    stopped = json.loads((run / "summary.json").read_text())
    assert stopped["status"] == "terminated", stopped
    # (a terminated run's summary has no training results; the restarts were checked on the endpoint)
    ckpts = sorted(run.glob("checkpoints/ckpt-*/manifest.json"))
    assert ckpts, f"no checkpoint in the runs volume: {sorted(p.name for p in run.rglob('*'))}"
    budget = stopped["env_steps"] + 1500
    # The stopped driver waits (10 s at most) for its actors to die; the resumed one needs their resources.
    wait_for("the stopped run's actors to be gone",
             lambda: not [cls for cls, _ in s.ray_state()["actors"] if cls in SHELLS], 90, 2)
    # and its node marked dead: the resumed trainer's container may be given the same IP address.
    wait_for("the stopped trainer's Ray node to be marked dead", lambda: len(s.ray_state()["nodes"]) == 3, 120, 3)
    t_resume = time.monotonic()
    resumed = s.resume(f"{RUNS}/chaos", budget, tmp_path)
    s.timings["resume_s"] = round(time.monotonic() - t_resume, 1)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert f"resumed from {ckpts[-1].parent.name}" in resumed.stdout, resumed.stdout[-3000:]
    done = s.compose("run", "--rm", "--no-deps", "-T", "--entrypoint", "cat", "trainer", f"{RUNS}/chaos/summary.json",
                     timeout=120).stdout
    final = json.loads(done)
    assert final["resumes"] == 1 and final["status"] in ("budget spent", "solved"), final
    assert final["env_steps"] >= budget if final["status"] == "budget spent" else True, final

    # ---- 8. a tiny search on the cluster: 2 trials, 1 seed; each trial runs on whichever node has room
    t_tune = time.monotonic()
    tune_out = f"{RUNS}/tune"
    cmd = ["run", "--rm", "--no-deps", "-T", "trainer", "python", "-m", "a2cper_dist.tune", "--address",
           "ray-head:6379", "--env", "CartPole-v1", "--trials", "2", "--seeds", "0", "--total-env-steps", "1500",
           "--out", tune_out, "--set", "replay.min_size=500", "--set", "eval.every_env_steps=1500",
           "--set", "eval.episodes=3", "--set", "worker.num_workers=1", "--set", "learner.compile=eager"]
    tuned = s.compose(*cmd, timeout=600, check=False, A2CPER_EXTRA_ARGS="")
    s.timings["tune_s"] = round(time.monotonic() - t_tune, 1)
    assert tuned.returncode == 0, tuned.stdout[-3000:] + tuned.stderr[-3000:]
    assert "best: trial" in tuned.stdout, tuned.stdout[-3000:]
    head = s.containers("ray-head")[0]

    def on_head(path: str) -> str:  # the runs volume as the head container sees it
        return s.docker("exec", head, "cat", path, timeout=60).stdout

    records = [json.loads(line) for line in on_head(f"{tune_out}/trials.jsonl").splitlines()]
    assert [r["trial"] for r in records] == [1, 2] and all(r["status"] == "complete" for r in records), records
    assert "learner:" in on_head(f"{tune_out}/best.yaml")
    state = s.ray_state()
    cluster = {n for n, ip in state["nodes"].items() if ip in worker_ips | {head_ip}}
    windows = []
    for r in records:
        run = f"{tune_out}/runs/{r['run_dirs'][0].split('/')[-1]}/seed-0"
        summary = json.loads(on_head(f"{run}/summary.json"))
        placement = summary["placement"]
        assert {placement["learner"], *placement["workers"]} <= cluster, (placement, state["nodes"])
        mtimes = s.docker("exec", head, "stat", "-c", "%Y", f"{run}/config.yaml", f"{run}/summary.json").stdout
        windows.append(tuple(int(x) for x in mtimes.split()))  # written as the run starts, as it ends
    s.timings["tune_trials_overlapped"] = windows[0][0] < windows[1][1] and windows[1][0] < windows[0][1]
    # ---- 9. the fixture's teardown removes everything and checks that nothing is left
