"""Static checks of the deployment files: docker-compose.yml, deploy/Dockerfile, deploy/prometheus.yml
and the Grafana provisioning. Nothing is built or started (no Docker, no Ray); the one external
tool is promtool, skipped when absent unless A2CPER_REQUIRE_PROMETHEUS=1.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "deploy" / "Dockerfile"
PROMETHEUS = ROOT / "deploy" / "prometheus.yml"
GRAFANA = ROOT / "deploy" / "grafana"
DASHBOARD = GRAFANA / "dashboards" / "a2cper.json"
DATASOURCE = GRAFANA / "provisioning" / "datasources" / "prometheus.yml"
DASHBOARD_PROVIDER = GRAFANA / "provisioning" / "dashboards" / "dashboards.yml"

SERVICES = {"ray-head", "ray-worker", "trainer", "prometheus", "grafana"}
RAY_SERVICES = ("ray-head", "ray-worker", "trainer")  # every container that runs a Ray process

# The series the driver's endpoint exports (counters with _total; histograms as their series).
HISTOGRAMS = ("a2cper_episode_return", "a2cper_learner_update_duration_seconds", "a2cper_weights_adoption_lag_seconds")
EXPORTED_METRICS = {
    # Only _bucket: prometheus_client leaves out a histogram's _sum and _count when its lowest bucket
    # is negative, as the return buckets are (returns can be negative).
    "a2cper_episode_return_bucket",
    "a2cper_learner_update_duration_seconds_bucket",
    "a2cper_learner_update_duration_seconds_sum",
    "a2cper_learner_update_duration_seconds_count",
    "a2cper_env_steps_total",
    "a2cper_episodes_total",
    "a2cper_episode_return_recent_mean",
    "a2cper_eval_return_mean",
    "a2cper_eval_return_std",
    "a2cper_replay_size",
    "a2cper_replay_capacity",
    "a2cper_replay_inserts_total",
    "a2cper_replay_samples_total",
    "a2cper_replay_priority_mass",
    "a2cper_replay_priority_max",
    "a2cper_importance_weight_mean",
    "a2cper_rate_limiter_waits_total",
    "a2cper_learner_updates_total",
    "a2cper_actor_loss",
    "a2cper_critic_loss",
    "a2cper_policy_entropy",
    "a2cper_weights_version",
    "a2cper_policy_lag_updates",
    "a2cper_worker_restarts_total",
    "a2cper_rejected_transitions_total",
    "a2cper_learner_skipped_updates_total",
    "a2cper_env_steps_per_second",
    "a2cper_updates_per_second",
    "a2cper_worker_env_steps_per_second",
    "a2cper_worker_weights_adoption_lag_seconds",
    "a2cper_weights_adoption_lag_seconds_bucket",
    "a2cper_weights_adoption_lag_seconds_sum",
    "a2cper_weights_adoption_lag_seconds_count",
}

METRIC_RE = re.compile(r"\ba2cper_[A-Za-z0-9_]+")


# ---------------------------------------------------------------- helpers

def compose() -> dict[str, Any]:
    doc = yaml.safe_load(COMPOSE.read_text())
    assert isinstance(doc, dict), f"{COMPOSE.name} is not a YAML mapping"
    return doc


def services() -> dict[str, Any]:
    svcs = compose().get("services")
    assert isinstance(svcs, dict), f"{COMPOSE.name} has no services mapping"
    return svcs


_VAR = re.compile(r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)")


def interpolate_defaults(value: str) -> str:
    """Resolve compose interpolation the way `docker compose` would with none of the variables set:
    ``${VAR:-default}`` / ``${VAR-default}`` take the default, ``$$`` is a literal ``$``; a variable
    with no default cannot be resolved statically and fails the test."""

    def sub(m: re.Match[str]) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, arg = m.group(1) or m.group(4), m.group(2), m.group(3)
        if op in (":-", "-"):
            return arg
        pytest.fail(f"{value!r}: ${{{name}}} has no default, so the value cannot be checked statically")

    return _VAR.sub(sub, value)


def environment(svc: dict[str, Any]) -> dict[str, str]:
    env = svc.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def as_argv(command: Any) -> list[str]:
    if isinstance(command, str):
        return shlex.split(command)
    assert isinstance(command, list), f"command must be a string or a list, got {command!r}"
    return [str(part) for part in command]


def trainer_launch_args() -> list[str]:
    """The launcher's arguments in the trainer's command, with compose defaults filled in."""
    argv = [interpolate_defaults(a) for a in as_argv(services()["trainer"].get("command"))]
    for i in range(len(argv) - 1):
        if argv[i] == "-m" and argv[i + 1] == "a2cper_dist.launch":
            return argv[i + 2:]
    pytest.fail(f"the trainer's command does not run `python -m a2cper_dist.launch`: {argv}")


def flag_value(argv: list[str], flag: str) -> str | None:
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in DOCKERFILE.read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if pending and line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        full = (pending + line).strip()
        pending = ""
        if full:
            word, _, rest = full.partition(" ")
            out.append((word.upper(), rest.strip()))
    assert not pending, "the Dockerfile ends inside a continued line"
    return out


def final_stage(instructions: list[tuple[str, str]]) -> list[tuple[str, str]]:
    starts = [i for i, (word, _) in enumerate(instructions) if word == "FROM"]
    assert starts, "the Dockerfile has no FROM"
    return instructions[starts[-1]:]


def dashboard_panels(panels: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for panel in panels:
        out.append(panel)
        out.extend(dashboard_panels(panel.get("panels") or []))  # collapsed rows nest their panels
    return out


def dashboard_exprs() -> list[str]:
    doc = json.loads(DASHBOARD.read_text())
    exprs = [t["expr"] for p in dashboard_panels(doc.get("panels") or []) for t in p.get("targets") or []
             if t.get("expr")]
    assert exprs, f"{DASHBOARD.relative_to(ROOT)} has no panel queries"
    return exprs


# ---------------------------------------------------------------- docker-compose.yml

def test_compose_parses_and_has_the_five_services():
    assert set(services()) >= SERVICES, f"missing services: {sorted(SERVICES - set(services()))}"


def test_every_published_port_is_bound_to_loopback():
    checked = 0
    for name, svc in services().items():
        for entry in svc.get("ports") or []:
            checked += 1
            if isinstance(entry, dict):  # long syntax
                assert entry.get("host_ip") == "127.0.0.1", f"{name}: port {entry} is not bound to 127.0.0.1"
            else:
                assert str(entry).startswith("127.0.0.1:"), \
                    f"{name}: port {entry!r} must be written as \"127.0.0.1:HOST:CONTAINER\""
                resolved = interpolate_defaults(str(entry))
                assert re.fullmatch(r"127\.0\.0\.1:\d+:\d+(/(tcp|udp))?", resolved), \
                    f"{name}: port {entry!r} (with defaults: {resolved!r}) is not 127.0.0.1:HOST:CONTAINER"
    assert checked >= 3, "expected the trainer's, Prometheus' and Grafana's ports to be published"


def test_the_ray_ports_are_not_published():
    for name in ("ray-head", "ray-worker"):
        assert not services()[name].get("ports"), f"{name} publishes ports; Ray stays on the compose network"


def test_trainer_command_uses_only_flags_the_launcher_knows():
    from a2cper_dist.launch import build_parser

    parser = build_parser()
    known = {opt for action in parser._actions for opt in action.option_strings}
    args = trainer_launch_args()
    used = [a.split("=", 1)[0] for a in args if a.startswith("--")]
    assert used, "the trainer's command passes no flags to the launcher"
    unknown = sorted(set(used) - known)
    assert not unknown, (
        f"the trainer's command (docker-compose.yml) uses {unknown}, which a2cper_dist.launch.build_parser() does "
        f"not define. --metrics-port/--metrics-host are being added to launch.py; until they land this test fails "
        f"on them by design. Known flags: {sorted(known)}")


def test_launcher_parser_accepts_the_trainer_command(capsys):
    from a2cper_dist.launch import build_parser

    args = trainer_launch_args()
    try:
        ns = build_parser().parse_args(args)
    except SystemExit as exc:
        err = capsys.readouterr().err.strip()
        pytest.fail(f"python -m a2cper_dist.launch rejects the trainer's arguments {args} (exit {exc.code}): {err}\n"
                    "(expected until --metrics-port/--metrics-host are added to a2cper_dist/launch.py)")
    assert ns.address == "ray-head:6379"
    assert ns.metrics_host == "0.0.0.0", "inside its container the endpoint must bind 0.0.0.0 for Prometheus"


def test_trainer_metrics_port_matches_published_port_and_prometheus_target():
    args = trainer_launch_args()
    assert flag_value(args, "--metrics-host") == "0.0.0.0"
    port = flag_value(args, "--metrics-port")
    assert port and port.isdigit() and int(port) > 0, f"the trainer needs a fixed --metrics-port, got {port!r}"
    published = [interpolate_defaults(str(p)) for p in services()["trainer"].get("ports") or []]
    assert any(p.startswith("127.0.0.1:") and p.endswith(f":{port}") for p in published), \
        f"the trainer publishes {published}, not container port {port} on 127.0.0.1"
    targets = [t for job in yaml.safe_load(PROMETHEUS.read_text())["scrape_configs"]
               for sc in job.get("static_configs") or [] for t in sc["targets"]]
    assert f"trainer:{port}" in targets, f"deploy/prometheus.yml scrapes {targets}, not trainer:{port}"


def test_every_ray_container_gets_the_shared_auth_token():
    for name in RAY_SERVICES:
        env = environment(services()[name])
        assert env.get("RAY_AUTH_MODE") == "token", f"{name}: RAY_AUTH_MODE must be token"
        token = env.get("RAY_AUTH_TOKEN", "")
        assert re.fullmatch(r"\$\{RAY_AUTH_TOKEN:\?[^}]+\}", token), \
            f"{name}: RAY_AUTH_TOKEN must come from the environment and be required (${{RAY_AUTH_TOKEN:?...}}), " \
            f"with no default token in the file; got {token!r}"


def test_trainer_and_workers_wait_for_a_healthy_head():
    svcs = services()
    assert svcs["ray-head"].get("healthcheck", {}).get("test"), "ray-head has no healthcheck"
    for name in ("trainer", "ray-worker"):
        dep = (svcs[name].get("depends_on") or {}).get("ray-head")
        assert isinstance(dep, dict) and dep.get("condition") == "service_healthy", \
            f"{name} must depend on ray-head with condition: service_healthy"


def test_healthchecks_and_volumes():
    svcs = services()
    for name in ("ray-head", "trainer", "prometheus", "grafana"):
        assert svcs[name].get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
    volumes = compose().get("volumes") or {}

    def mounts(name: str) -> dict[str, str]:
        return {str(v).split(":")[1]: str(v).split(":")[0] for v in svcs[name].get("volumes") or []}

    assert mounts("trainer").get("/app/runs") in volumes, "the trainer's /app/runs must be a named volume"
    # a tune trial runs on any node and writes its runs there: every Ray node shares the trainer's volume
    for name in ("ray-head", "ray-worker"):
        assert mounts(name).get("/app/runs") == mounts("trainer")["/app/runs"], f"{name} must mount the runs volume"
    assert mounts("prometheus").get("/prometheus") in volumes, "Prometheus' data must be a named volume"
    assert mounts("prometheus").get("/etc/prometheus/prometheus.yml") == "./deploy/prometheus.yml"


def test_compose_builds_the_one_image_from_deploy_dockerfile():
    for name in RAY_SERVICES:
        build = services()[name].get("build")
        assert isinstance(build, dict), f"{name} has no build section"
        assert (ROOT / build.get("context", ".")).resolve() == ROOT, f"{name}: build context must be the repo root"
        assert (ROOT / build["dockerfile"]).resolve() == DOCKERFILE, f"{name}: dockerfile must be deploy/Dockerfile"


def test_grafana_provisioning_mounts_exist():
    for volume in services()["grafana"].get("volumes") or []:
        source = str(volume).split(":")[0]
        if source.startswith("./"):
            assert (ROOT / source).exists(), f"grafana mounts {source}, which is not in the repo"


# ---------------------------------------------------------------- deploy/Dockerfile

def test_dockerfile_copies_only_files_that_exist():
    copied = []
    for word, rest in dockerfile_instructions():
        if word not in ("COPY", "ADD"):
            continue
        if rest.startswith("["):
            parts = json.loads(rest)
        else:
            parts = shlex.split(rest)
        if any(p.startswith("--from") for p in parts):
            continue  # from another build stage, not from the context
        parts = [p for p in parts if not p.startswith("--")]
        assert len(parts) >= 2, f"{word} {rest}: needs a source and a destination"
        for source in parts[:-1]:
            copied.append(source)
            assert not re.search(r"[*?\[]", source), f"{word} {source}: use explicit paths, not wildcards"
            assert (ROOT / source).exists(), f"the Dockerfile copies {source}, which does not exist in the repo"
    assert copied, "the Dockerfile copies nothing"
    assert "pyproject.toml" in copied


def test_dockerfile_runs_as_a_non_root_user():
    stage = final_stage(dockerfile_instructions())
    users = [i for i, (word, _) in enumerate(stage) if word == "USER"]
    runs = [i for i, (word, _) in enumerate(stage) if word in ("CMD", "ENTRYPOINT")]
    assert users, "the final stage never switches USER (it would run as root)"
    assert runs, "the final stage has no CMD or ENTRYPOINT"
    last_user = stage[users[-1]][1].split(":")[0].strip()
    assert last_user not in ("root", "0"), f"the last USER is {last_user!r}"
    assert users[-1] < min(runs), "USER must come before CMD/ENTRYPOINT"


def test_dockerfile_base_and_cpu_torch():
    instructions = dockerfile_instructions()
    stage = final_stage(instructions)
    # Every stage starts FROM ${BASE_IMAGE}, whose default is the official image (offline builds
    # pass another, docker-compose.offline.yml).
    assert ("ARG", "BASE_IMAGE=python:3.11-slim") in instructions
    assert stage[0][1].split()[0] == "${BASE_IMAGE}"
    runs = " ".join(rest for word, rest in instructions if word == "RUN")
    assert re.search(r"pip install torch==\S+ --index-url https://download\.pytorch\.org/whl/cpu", runs), \
        "torch must come from the CPU wheel index"
    # torch, then the requirements, then the package (--no-deps): three layers, so that a code change
    # re-installs neither torch nor Ray, and the package's torch requirement is already met.
    assert runs.index("download.pytorch.org/whl/cpu") < runs.index("-r /tmp/requirements.txt") \
        < runs.index("--no-deps --target /opt/a2cper /src"), "install torch, the requirements, then the package"


def test_the_image_takes_the_tune_extra_and_the_wheelhouse_the_same():
    """deploy/deps.py lists the requirements and the extras named; the Dockerfile and the offline wheelhouse
    both ask for the tune extra by default, so an offline build finds every wheel the image installs."""
    def deps(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(ROOT / "deploy" / "deps.py"), str(ROOT / "pyproject.toml"), *args],
                              capture_output=True, text=True, timeout=60)

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+, as the image's and deps.py's
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    plain = deps().stdout.splitlines()
    assert plain == [d for d in project["dependencies"] if not d.startswith("torch")]
    assert deps("--extras", "tune").stdout.splitlines() == plain + project["optional-dependencies"]["tune"]
    bad = deps("--extras", "tune,nope")
    assert bad.returncode != 0 and "nope" in bad.stderr
    assert ("ARG", "EXTRAS=tune") in dockerfile_instructions()
    runs = " ".join(rest for word, rest in dockerfile_instructions() if word == "RUN")
    assert '--extras "$EXTRAS"' in runs
    for script in ("wheelhouse.sh", "prepare.sh"):
        assert 'deps.py --extras "${EXTRAS-tune}"' in (ROOT / "deploy" / "offline" / script).read_text(), script


# ---------------------------------------------------------------- Grafana

def test_dashboard_uses_only_exported_metrics():
    used = {name for expr in dashboard_exprs() for name in METRIC_RE.findall(expr)}
    unknown = sorted(used - EXPORTED_METRICS)
    assert not unknown, f"the dashboard queries metrics the driver does not export: {unknown}"


def test_dashboard_shows_every_exported_metric():
    used = {name for expr in dashboard_exprs() for name in METRIC_RE.findall(expr)}
    missing = sorted(m for m in EXPORTED_METRICS if m not in used
                     and not any(m.startswith(h) and f"{h}_bucket" in used for h in HISTOGRAMS))
    assert not missing, f"no dashboard panel shows {missing}"


def test_dashboard_uses_the_provisioned_datasource():
    uid = yaml.safe_load(DATASOURCE.read_text())["datasources"][0]["uid"]
    doc = json.loads(DASHBOARD.read_text())
    for panel in dashboard_panels(doc["panels"]):
        if panel.get("type") == "row":
            continue
        for ds in [panel.get("datasource")] + [t.get("datasource") for t in panel.get("targets") or []]:
            assert isinstance(ds, dict) and ds.get("uid") == uid, \
                f"panel {panel.get('title')!r} uses datasource {ds!r}, not the provisioned uid {uid!r}"


def test_grafana_provisioning_files():
    ds = yaml.safe_load(DATASOURCE.read_text())["datasources"]
    assert ds[0]["type"] == "prometheus" and ds[0]["url"] == "http://prometheus:9090"
    provider = yaml.safe_load(DASHBOARD_PROVIDER.read_text())["providers"][0]
    grafana_mounts = {str(v).split(":")[1]: str(v).split(":")[0] for v in services()["grafana"]["volumes"]}
    mounted = grafana_mounts.get(provider["options"]["path"])
    assert mounted and (ROOT / mounted / DASHBOARD.name).is_file(), \
        f"the provider reads {provider['options']['path']}, which is not where deploy/grafana/dashboards is mounted"


def test_metric_list_matches_the_exporter():
    metrics = pytest.importorskip("a2cper_dist.telemetry.metrics",
                                  reason="a2cper_dist.telemetry.metrics is not there yet")
    # Histograms are always collected, so their series come from the collector itself; gauges and
    # counters appear only once the driver sets them, so they come from the declared names.
    families = {family.name: family for family in metrics.RunMetrics().collect()}
    exported = set()
    for name, (kind, _help) in metrics.DESCRIPTIONS.items():
        if kind == "counter":
            exported.add(f"{name}_total")
        elif kind == "histogram":
            exported |= {sample.name for sample in families[name].samples}
        else:
            exported.add(name)
    assert exported == EXPORTED_METRICS, (
        f"EXPORTED_METRICS in this test and a2cper_dist.telemetry.metrics disagree: only in the exporter "
        f"{sorted(exported - EXPORTED_METRICS)}, only in the test {sorted(EXPORTED_METRICS - exported)}")


# ---------------------------------------------------------------- Prometheus

def test_prometheus_scrapes_trainer_and_ray():
    doc = yaml.safe_load(PROMETHEUS.read_text())
    assert doc["global"]["scrape_interval"] == "5s"
    statics = {t for job in doc["scrape_configs"] for sc in job.get("static_configs") or [] for t in sc["targets"]}
    assert {"trainer:9095", "ray-head:8080"} <= statics
    dns = [sd for job in doc["scrape_configs"] for sd in job.get("dns_sd_configs") or []]
    assert any("ray-worker" in sd["names"] and sd.get("type") == "A" and sd.get("port") == 8080 for sd in dns), \
        "ray-worker replicas must be found by DNS (names: [ray-worker], type: A, port: 8080)"


RAY_TOKEN_FILE = "/tmp/ray-auth-token"  # where the Prometheus service's entrypoint writes $RAY_AUTH_TOKEN


def test_prometheus_sends_the_ray_token_to_ray_metrics():
    # Ray's metrics endpoints answer 401 without the cluster's token when token auth is on.
    doc = yaml.safe_load(PROMETHEUS.read_text())
    for job in doc["scrape_configs"]:
        if job["job_name"].startswith("ray-"):
            assert job.get("authorization") == {"type": "Bearer", "credentials_file": RAY_TOKEN_FILE}, job["job_name"]
    prom = services()["prometheus"]
    assert RAY_TOKEN_FILE in " ".join(as_argv(prom.get("entrypoint"))), "the entrypoint must write the token file"
    assert re.fullmatch(r"\$\{RAY_AUTH_TOKEN:\?[^}]+\}", environment(prom).get("RAY_AUTH_TOKEN", ""))


def test_promtool_check_config(tmp_path):
    promtool = shutil.which("promtool")
    if promtool is None:
        if os.environ.get("A2CPER_REQUIRE_PROMETHEUS") == "1":
            pytest.fail("promtool is not on PATH and A2CPER_REQUIRE_PROMETHEUS=1 (apt-get install prometheus)")
        pytest.skip("promtool is not on PATH (apt-get install prometheus); set A2CPER_REQUIRE_PROMETHEUS=1 to fail")
    # promtool checks that the token file exists: point it at one (the container writes the real one).
    token = tmp_path / "ray-auth-token"
    token.write_text("t")
    config = tmp_path / "prometheus.yml"
    config.write_text(PROMETHEUS.read_text().replace(RAY_TOKEN_FILE, str(token)))
    proc = subprocess.run([promtool, "check", "config", str(config)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, f"promtool check config failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"


def test_grafana_has_no_default_admin_password_and_anonymous_viewers_only_view():
    grafana = services()["grafana"]
    env = grafana["environment"]
    assert env["GF_AUTH_ANONYMOUS_ENABLED"] == "true" and env["GF_AUTH_ANONYMOUS_ORG_ROLE"] == "Viewer"
    password = str(env["GF_SECURITY_ADMIN_PASSWORD"])
    assert password == "${GRAFANA_ADMIN_PASSWORD:-}", f"the admin password must not default to a known one: {password}"
    script = " ".join(str(x) for x in grafana["entrypoint"])
    assert 'if [ -z "$$GF_SECURITY_ADMIN_PASSWORD" ]' in script and "/dev/urandom" in script
    assert "export GF_SECURITY_ADMIN_PASSWORD" in script and "exec /run.sh" in script  # the image's own entrypoint
    offline = yaml.safe_load((ROOT / "docker-compose.offline.yml").read_text())["services"].get("grafana", {})
    assert "environment" not in offline and "entrypoint" not in offline, "the offline override must not undo it"


def test_deploy_readme_says_how_grafana_and_the_trainers_endpoint_are_protected():
    text = " ".join((ROOT / "deploy" / "README.md").read_text().split())
    assert "Anonymous read-only viewing" in text and "no `admin`/`admin` login" in text
    assert "That endpoint is unauthenticated" in text and "trainer:9095/metrics" in text


# ---------------------------------------------------------------- .ci/run

def test_ci_ends_only_what_it_started():
    """No broad kill (every prometheus, all of Ray): pytest runs in a session of its own, ended by its id."""
    ci = ROOT / ".ci" / "run"
    text = ci.read_text()
    code = "\n".join(line.split("#", 1)[0] for line in text.splitlines())  # the commands, not the comments
    assert subprocess.run(["bash", "-n", str(ci)], capture_output=True).returncode == 0
    for broad in ("pkill", "killall", "ray stop", "kill 0", "kill -- -"):
        assert broad not in code, f".ci/run must not {broad!r}: it would end processes it did not start"
    assert "setsid --wait pytest -ra --durations=25 &" in code and 'TEST_SID=$!' in code and 'wait "$TEST_SID"' in code
    assert "$2 == sid" in code and 'kill -TERM "$DOCKERD_PID"' in code  # the session's processes; dockerd by pid
    assert 'pip install -e ".[test]"' in code and 'exit "$rc"' in code  # installs itself, exits with pytest's code
    assert "policy-rc.d" in code  # the packaged Prometheus is never started, so nothing needs stopping


def test_ci_session_cleanup_ends_what_the_session_left_and_nothing_else(tmp_path):
    """The cleanup's own lines, run against a session with a process left behind and one outside it."""
    ci = (ROOT / ".ci" / "run").read_text()
    helper = ci[ci.index("session_pids() {"):ci.index("cleanup() {")]
    script = tmp_path / "t.sh"
    script.write_text(helper + """
setsid --wait bash -c 'sleep 300 & exit 3' &
TEST_SID=$!
wait "$TEST_SID"; echo "rc=$?"
sleep 301 & OUTSIDE=$!
echo "left=$(session_pids "$TEST_SID" | wc -l)"
kill -TERM $(session_pids "$TEST_SID"); sleep 1
echo "after=$(session_pids "$TEST_SID" | wc -l)"
kill -0 "$OUTSIDE" && echo outside=alive; kill "$OUTSIDE"
""")
    out = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=30).stdout.split()
    assert out == ["rc=3", "left=1", "after=0", "outside=alive"], out
