"""``python -m a2cper_dist.launch``: the command line.

Flags map onto the config tree; precedence is defaults < the env's file in
``configs/`` (or ``--config``) < these flags < ``--set``.
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import socket
import sys
import threading
import time
from pathlib import Path

from a2cper_dist import config as config_mod
from a2cper_dist.config import Config, ConfigError
from a2cper_dist.runtime import netaddr

LAUNCHED_AT = time.time()
DEFAULT_METRICS_PORT = 9095
METRICS_SPARE_PORTS = 9
REPO_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def build_parser() -> argparse.ArgumentParser:
    d = Config()
    p = argparse.ArgumentParser(
        prog="python -m a2cper_dist.launch",
        description="Train A2CPER (attention actor-critic with prioritized replay), or a baseline (--algo), with "
                    "Ray env workers, a replay actor and a learner actor. Stops when the greedy evaluation reaches the "
                    "env's "
                    "reward threshold, or when the env-step budget is spent.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="config fields for --set (section.field = default: meaning):\n" + config_mod.describe(),
    )
    p.add_argument("--env", default=None, help=f"gymnasium env id, or module:EnvId to import module first "
                                                f"(default: {d.run.env_id})")
    p.add_argument("--algo", default=None, choices=config_mod.ALGOS,
                   help=f"algorithm (default: {d.run.algo}); the baselines start from their own defaults "
                        "(python -m a2cper_dist.config --algo NAME shows them)")
    p.add_argument("--workers", type=int, default=None, help=f"env-worker actors (default: {d.worker.num_workers})")
    p.add_argument("--workers-per-process", type=int, default=None,
                   help="env workers sharing one Ray process, each in its own thread (default: "
                        f"{d.worker.workers_per_process}); with many more workers than cores, sharing saves each "
                        "process's own CPU (16 workers on 2 cores: 8 per process, docs/scaling.md)")
    p.add_argument("--envs-per-worker", type=int, default=None,
                   help="env copies per worker, stepped with one batched inference "
                        f"(default: {d.worker.envs_per_worker})")
    p.add_argument("--config", default=None, help="YAML config file (default: configs/<env>.yaml when it exists)")
    p.add_argument("--seed", type=int, default=None, help=f"base seed (default: {d.run.seed})")
    p.add_argument("--total-env-steps", type=int, default=None,
                   help=f"env-step budget over all workers (default: {d.run.total_env_steps:,}, or the env's config)")
    p.add_argument("--address", default=None,
                   help="join an existing Ray cluster at this address (e.g. 127.0.0.2:6379 or 'auto'); "
                        "default: start an embedded local Ray")
    p.add_argument("--node-ip", default=None,
                   help="node IP of the embedded Ray; a loopback address keeps it off the network (default: 127.0.0.2, "
                        "or 127.0.0.1, with a line saying so, where 127.0.0.2 is not on the loopback, as on a "
                        "stock macOS)")
    p.add_argument("--run-dir", default=None, help="where the run writes its files (default: runs/<env>-<timestamp>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override any config field (repeatable), e.g. --set learner.gamma=0.98")
    p.add_argument("--metrics-port", type=int, default=None,
                   help="port of the run's Prometheus endpoint /metrics; 0 turns it off "
                        f"(default: {DEFAULT_METRICS_PORT}, "
                        f"or the next free one of the {METRICS_SPARE_PORTS} after it when taken)")
    p.add_argument("--metrics-host", default="127.0.0.1",
                   help="address the metrics endpoint binds to (default: 127.0.0.1, this machine only)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its latest complete checkpoint, with its saved config "
                        "(--set still applies, e.g. to raise run.total_env_steps)")
    p.add_argument("--trust-env-module", action="store_true",
                   help="with --resume: import the module that the run directory's env id (module:EnvId) names; "
                        "a run directory is data, and without this nothing it names is imported")
    p.add_argument("--no-early-stop", action="store_true", help="run the whole budget even once solved")
    p.add_argument("--in-process", action="store_true", help="run the same wiring without Ray, in this process")
    p.add_argument("--tensorboard", action="store_true",
                   help="also log progress.csv's scalars and the learner's losses to RUN_DIR/tensorboard "
                        "(needs the tensorboard extra)")
    return p


def env_config_name(env_id: str) -> str:
    """``CartPole-v1`` -> ``cartpole``; ``mod:My-Env-v0`` -> ``myenv``."""
    name = env_id.split(":")[-1].split("/")[-1]
    name = re.sub(r"-v\d+$", "", name)
    return re.sub(r"[^a-z0-9]", "", name.lower())


def default_config_file(env_id: str) -> Path | None:
    for root in (Path.cwd() / "configs", REPO_CONFIGS):
        path = root / f"{env_config_name(env_id)}.yaml"
        if path.is_file():
            return path
    return None


def resume_config(args: argparse.Namespace) -> tuple[Config, Path, list[str]]:
    """The config a run saved in RUN_DIR/config.yaml, with ``--set`` on top; other flags are refused.

    Returns the config, the file, and one ``section.field old -> new`` per field ``--set`` changed.
    A changed ``learner.batch_size``, ``learner.replay_ratio`` or ``run.total_env_steps`` applies
    from the checkpoint on: the replay samples batches of the new size, its rate limiter holds the
    learner to the new ratio with the lead it had carried over, and the importance-weight beta
    anneals from where it stands to 1 at the new budget (see ``replay.snapshot.restore``). Fields
    the checkpoint cannot take (``replay.capacity``, ``replay.alpha``, the networks' shapes) are
    refused when the checkpoint is checked.
    """
    run_dir = Path(args.resume)
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"--resume {run_dir}: no config.yaml there; is it a run directory?")
    given = [f"--{name.replace('_', '-')}" for name in ("env", "algo", "workers", "workers_per_process",
                                                       "envs_per_worker", "config", "seed", "total_env_steps",
                                                       "run_dir") if getattr(args, name) is not None]
    if given:
        raise ConfigError(f"--resume uses the run's saved config; instead of {', '.join(given)} use --set")
    saved = config_mod.load_yaml(path)
    sections = {k: v for k, v in saved.items() if k in config_mod.SECTIONS}
    saved_cfg = cfg = config_mod.merge(Config(), sections, str(path))
    for text in args.overrides:
        cfg = config_mod.merge(cfg, config_mod.parse_override(text), "--set")
    config_mod.validate(cfg)
    return cfg, path, changed_fields(saved_cfg, cfg)


def changed_fields(before: Config, after: Config) -> list[str]:
    """``section.field old -> new`` for each field that differs, in the config tree's order."""
    old, new = before.to_dict(), after.to_dict()
    return [f"{section}.{name} {old[section][name]!r} -> {value!r}"
            for section, values in new.items() for name, value in values.items() if old[section][name] != value]


def resolve_config(args: argparse.Namespace) -> tuple[Config, Path | None]:
    env_id = args.env or Config().run.env_id
    path = Path(args.config) if args.config else default_config_file(env_id)
    flags = [f"run.env_id={env_id}"] if args.env or path is None else []
    for flag, key in (("algo", "run.algo"), ("workers", "worker.num_workers"),
                      ("workers_per_process", "worker.workers_per_process"),
                      ("envs_per_worker", "worker.envs_per_worker"),
                      ("seed", "run.seed"), ("total_env_steps", "run.total_env_steps")):
        value = getattr(args, flag)
        if value is not None:
            flags.append(f"{key}={value}")
    if args.no_early_stop:
        flags.append("run.early_stop=false")
    if args.in_process:
        flags.append("run.in_process=true")
    cfg = config_mod.load(path, flags + list(args.overrides))
    if args.env and cfg.run.env_id != args.env:
        raise ConfigError(f"--env {args.env} disagrees with run.env_id={cfg.run.env_id} set in the config")
    return cfg, path


def default_run_dir(env_id: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", env_id)
    return Path("runs") / f"{safe}-{time.strftime('%Y%m%d-%H%M%S')}"


def check_address(address: str, timeout_s: float = 5.0) -> None:
    """Fails fast, with a message, when nothing answers at ``host:port`` (Ray itself retries for minutes)."""
    if address in ("auto", "local") or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--address {address!r}: expected HOST:PORT of a Ray head (e.g. 127.0.0.2:6379), or 'auto'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(f"nothing answers at {address} ({exc.strerror or exc}); is `ray start --head` running "
                              "there?") from None


def check_run(cfg: Config, info, *, address: str | None = None, tensorboard: bool = False,
              mlp_hint: str = "use --set network.encoder=mlp") -> None:
    """What ``launch`` and ``api.train`` check before anything starts: the encoder fits the env and this machine
    (``nn.policy.check_network``), the cluster answers, TensorBoard is installed when asked for.

    Raises:
        ConfigError: attention on a single feature, a network this machine cannot hold, or TensorBoard asked for
            and not installed.
        ConnectionError: nothing answers at ``address``.
    """
    from a2cper_dist.nn.policy import check_network

    check_network(cfg, info.encoder.dim, info.num_actions, mlp_hint=mlp_hint)
    if address:
        check_address(address)
    if tensorboard:
        from a2cper_dist.telemetry import tensorboard as tb

        if not tb.available():
            raise ConfigError(tb.INSTALL_HINT)


def check_checkpoint(checkpoint, cfg: Config, info) -> None:
    """Decodes the checkpoint's learner and replay once here: a bad part is a one-line error before any actor starts."""
    from a2cper_dist.persist.learner_codec import learner_on_cpu
    from a2cper_dist.replay import store

    store.stores_from_bytes(checkpoint.replay, cfg, info.encoder.dim, info.num_actions,
                            source=str(checkpoint.path / "replay.msgpack"))
    learner_on_cpu(cfg, info.encoder.dim, info.num_actions, checkpoint.learner, str(checkpoint.path / "learner.pt"))


def _import_ahead() -> None:
    """Imports, in a thread while ``ray.init`` waits for Ray's processes to boot, what the driver's checks then
    need: torch (1.6 s here) and the torch._dynamo and torch._inductor (1.8 s) that a build on the meta device
    (``nn.policy.planned_bytes``' parameter count) pulls in. The driver's own imports then find them loaded, or wait
    for this thread; a failure is left to them to report. The thread runs at a lower priority (nice 10, this
    thread alone), so that Ray's booting processes get the cores first: 0.3 s sooner to the first env step in
    each of 4 rounds (``bench/results/startup-import-thread-niced-20261221.json``)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)  # Linux: this thread only; Ray's boot first
    except (AttributeError, OSError):
        pass
    try:
        import torch

        with torch.device("meta"):
            torch.empty(1).normal_()
    except Exception:
        pass


def start_ray_early(args: argparse.Namespace) -> None:
    """Starts a fresh run's embedded Ray before torch is imported, so that Ray's processes boot meanwhile.

    Best effort: a config, env or flag that fails here is reported by ``main``'s checks before Ray starts,
    and a Ray that did not start here is started (and its failure reported) by the backend as before. The
    network checks (``check_run``) need torch, so a network the env cannot have or this machine cannot hold
    is refused after this Ray started: still one line and exit code 2, a few seconds later.
    """
    if args.resume or args.address or os.environ.get("A2CPER_EARLY_RAY") == "0":
        return
    from a2cper_dist.runtime import embedded
    from a2cper_dist.runtime.envs import check_env

    try:
        cfg, _ = resolve_config(args)
        if cfg.run.in_process or args.tensorboard or (args.metrics_port is not None
                                                      and not 0 <= args.metrics_port <= 65535):
            return  # the tensorboard check imports torch anyway; a bad port is refused before Ray, by main
        check_env(cfg.run.env_id, cfg.env)
        threading.Thread(target=_import_ahead, name="import-ahead", daemon=True).start()
        embedded.start(cfg, netaddr.node_ip(args.node_ip, embedded=True, echo=lambda line: None))
    except Exception:
        return


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_ray_early(args)
    from a2cper_dist.persist.checkpoint_dir import complete_checkpoints, latest_checkpoint
    from a2cper_dist.persist.errors import CheckpointError
    from a2cper_dist.persist.serialization import SerializationError
    from a2cper_dist.runtime.envs import EnvError, check_env

    checkpoint = None
    changes: list[str] = []
    try:
        cfg, path, changes = resume_config(args) if args.resume else (*resolve_config(args), [])
        if args.resume:
            checkpoint = latest_checkpoint(Path(args.resume) / "checkpoints", cfg.checkpoint.max_bytes)
        if args.resume:
            from a2cper_dist.use.trained import env_to_import

            env_to_import(cfg.run.env_id, None, args.trust_env_module, str(path))
        info = check_env(cfg.run.env_id, cfg.env)
        if args.metrics_port is not None and not 0 <= args.metrics_port <= 65535:
            raise ConfigError(f"--metrics-port must be in [0, 65535], got {args.metrics_port}")
        check_run(cfg, info, address=args.address, tensorboard=args.tensorboard)
        if checkpoint is not None:
            check_checkpoint(checkpoint, cfg, info)
            newest = complete_checkpoints(Path(args.resume, "checkpoints"))[0]
            if newest != checkpoint.path:
                print(f"warning: {newest} is damaged; resuming from the older {checkpoint.path.name}", file=sys.stderr)
    except (ConfigError, EnvError, CheckpointError, SerializationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(f"error: cannot reach the Ray cluster: {exc}", file=sys.stderr)
        return 1
    run_dir = Path(args.resume or args.run_dir or default_run_dir(cfg.run.env_id))
    from a2cper_dist.runtime.backends import BackendError
    from a2cper_dist.runtime.driver import Driver

    if path is not None:
        print(f"config: {path}")
    if changes:
        assert checkpoint is not None  # --set changes come only with --resume, which found a checkpoint
        print(f"resume with --set: {', '.join(changes)} (from {checkpoint.path.name} on)")
    node_ip = netaddr.node_ip(args.node_ip, embedded=args.address is None and not cfg.run.in_process)
    try:
        summary = Driver(cfg, info, run_dir, address=args.address, node_ip=node_ip, launched_at=LAUNCHED_AT,
                         metrics_host=args.metrics_host,
                         metrics_port=DEFAULT_METRICS_PORT if args.metrics_port is None else args.metrics_port,
                         metrics_spare_ports=METRICS_SPARE_PORTS if args.metrics_port is None else 0,
                         resume=checkpoint, tensorboard_dir=run_dir / "tensorboard" if args.tensorboard else None).run()
    except KeyboardInterrupt:
        print(f"interrupted; continue with: python -m a2cper_dist.launch --resume {run_dir}", file=sys.stderr)
        return 130
    except BackendError as exc:
        hint = (f"; continue from its last checkpoint with: python -m a2cper_dist.launch --resume {run_dir}"
                if complete_checkpoints(run_dir / "checkpoints")
                else f"; run dir: {run_dir}")
        print(f"error: {exc}{hint}", file=sys.stderr)
        return 1
    except ConnectionError as exc:
        print(f"error: cannot reach the Ray cluster at {args.address}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        if exc.errno != errno.EADDRINUSE:
            raise
        print(f"error: cannot serve metrics on {args.metrics_host}:{args.metrics_port or DEFAULT_METRICS_PORT}: "
              f"{exc.strerror}; "
              "pick another --metrics-port, or 0 to turn metrics off", file=sys.stderr)
        return 2
    if summary["solved"]:
        result = (f"solved at {summary['solved_at_env_steps']:,} env steps in {summary['solved_at_seconds']:.1f} s "
                  f"(eval {summary['eval_return_mean']:.1f} >= {summary['reward_threshold']:g})")
    else:
        result = (f"not solved: {summary['env_steps']:,} env steps in {summary['wall_seconds']:.1f} s, "
                  f"last eval {summary['eval_return_mean']}")
    print(f"run dir: {run_dir} | {result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
