"""One typed config tree: defaults < YAML file < ``--set section.field=value``.

Every section is a frozen dataclass and every field has a one-line docstring
(the string literal under it), which ``describe()`` and the README reuse.
"""

from __future__ import annotations

import ast
import collections.abc
import dataclasses
import inspect
import math
import textwrap
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from a2cper_dist.algos.defaults import DEFAULTS, ON_POLICY


class ConfigError(ValueError):
    """A user mistake in a config file or override; the message names the field."""


@dataclass(frozen=True)
class RunConfig:
    env_id: str = "CartPole-v1"
    """Gymnasium id, or ``module:EnvId`` to import ``module`` first (it registers the env)."""
    algo: str = "a2cper"
    """``a2cper``, or a baseline: ``dqn`` (double DQN, PER), ``reinforce``, ``ac`` (n-step A2C), ``acer``; each
    starts from its own defaults."""
    seed: int = 0
    """Base seed: networks, env workers (``seed + worker index``), evaluation."""
    total_env_steps: int = 100_000
    """Budget of environment steps over all workers."""
    early_stop: bool = True
    """Stop as soon as a greedy evaluation reaches the env's reward threshold."""
    in_process: bool = False
    """Run the same wiring without Ray, in one process (debugging)."""


ENV_WRAPPERS = ("GrayscaleObservation", "ResizeObservation", "FrameStackObservation", "FilterObservation",
                "FlattenObservation")
"""The gymnasium wrappers ``env.wrappers`` may name (``gymnasium.wrappers.<name>``; nothing else is looked up)."""


@dataclass(frozen=True)
class EnvConfig:
    wrappers: tuple[Mapping[str, Any], ...] = ()
    """Gymnasium observation wrappers applied in order in front of every copy of the env (workers, evaluation,
    video, a trained policy): a list of ``{name: ResizeObservation, kwargs: {shape: [12, 12]}}``; names from
    ``GrayscaleObservation``, ``ResizeObservation`` (needs the ``images`` extra), ``FrameStackObservation``,
    ``FilterObservation``, ``FlattenObservation``."""
    image_layout: str = "auto"
    """How an image observation (a rank-3 integer Box in [0, 255]) is laid out: ``hwc``, ``chw``, or ``auto``
    (channels first only when the first axis is shorter than the last; a tie such as (10, 10, 10) is channels
    last)."""
    image_high: float = 0.0
    """The most an image observation's values reach, which the networks divide them by; 0: the Box's own high (255
    for frames). A grid of indices declared as a [0, 255] Box (MiniGrid's object, colour and state indices reach
    10) otherwise reaches the networks as values of at most 0.04."""


@dataclass(frozen=True)
class NetworkConfig:
    encoder: str = "attention"
    """``attention`` (feature tokens + self-attention) or ``mlp`` (the no-attention ablation)."""
    d_model: int = 32
    """Token width of the attention encoder."""
    num_heads: int = 4
    """Attention heads; must divide ``d_model``."""
    hidden: int = 64
    """Width of the MLP head after pooling (and of the ``mlp`` encoder)."""
    max_tokens: int = 8
    """Most tokens of the attention encoder (>= 2): an observation of more features gets one token per group of
    ``ceil(F / max_tokens)`` neighbouring features (a linear projection of each group), so the update's cost stays
    bounded in F. At 8 a 64-feature update costs about twice a 4-feature one; at 16 about four times (measured:
    docs/algorithms.md)."""
    image_tokens: int = 36
    """Most tokens of an image observation, or of a Dict's image part (>= 2): the cells of the convolutional stem's
    feature map, whose patch is the smallest that keeps at most this many (10x10: 2x2 patches, 25 tokens; 24x24:
    4x4, 36)."""


@dataclass(frozen=True)
class LearnerConfig:
    gamma: float = 0.99
    """Discount factor, in [0, 1]."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor (> 0)."""
    critic_lr: float = 2e-3
    """Adam learning rate of the critic (> 0)."""
    batch_size: int = 128
    """Transitions per update."""
    replay_ratio: float = 0.5
    """Updates per env step that the rate limiter holds the learner to (> 0)."""
    tau: float = 0.04
    """Polyak rate of the target networks, in (0, 1]; 1 with ``target_update_period`` K is a hard update."""
    target_update_period: int = 4
    """Updates between target-network updates (a multiple of ``batches_per_call`` computes targets once per call)."""
    max_grad_norm: float = 10.0
    """Global-norm gradient clip per network; 0 disables clipping."""
    entropy_coef: float = 0.01
    """Entropy bonus of the actor loss (>= 0)."""
    critic_loss: str = "huber"
    """``huber`` or ``mse``."""
    actor_loss: str = "all_actions"
    """``all_actions`` (sum over actions of pi * advantage) or ``sampled`` (paper eq. 6-7, truncated ratio)."""
    ratio_clip: float = 10.0
    """Truncation ``c`` of the importance ratio in the ``sampled`` actor loss."""
    publish_every: int = 10
    """Updates between actor-weight publications to the env workers."""
    batches_per_call: int = 4
    """Batches fetched from the replay per request (fewer round trips)."""
    prefetch: bool = True
    """Request the next batches before training on the current ones (their priorities then lag one request)."""
    device: str = "auto"
    """``auto`` (CUDA when present), ``cpu`` or ``cuda``."""
    torch_threads: int = 1
    """Torch intra-op threads of the learner."""
    compile: str = "auto"
    """torch.compile of the update (same maths, a few fused kernels; see ``a2cper_dist/nn/compiled.py``): ``eager``,
    ``blocking`` (compile before the first update: tens of seconds on a machine whose inductor cache is empty,
    about two after), ``background`` (eager updates until the compiled ones are ready), ``auto``
    (``background`` under Ray, ``eager`` in-process, which keeps in-process runs deterministic)."""
    malloc_mmap_threshold: int = 1048576
    """Bytes: in the learner's process, blocks this large get their own mmap, so long runs cannot fragment
    its heap (glibc only; see ``a2cper_dist/telemetry/heap.py``). 0 keeps glibc's dynamic threshold: 10 to 25%
    more updates/s with batches of 1024 (measured), but the learner's memory grows through the run."""


@dataclass(frozen=True)
class ReplayConfig:
    capacity: int = 100_000
    """Transitions held; the oldest are overwritten."""
    prioritized: bool = True
    """Prioritized sampling; false is the uniform-replay ablation."""
    alpha: float = 0.6
    """Priority exponent (>= 0): ``p = (|delta| + eps) ** alpha``."""
    beta0: float = 0.4
    """Initial importance-weight exponent, in [0, 1], annealed to 1 over ``total_env_steps``."""
    eps: float = 1e-3
    """Added to ``|delta|`` so no transition has zero priority (> 0)."""
    min_size: int = 1_000
    """Transitions stored before the first sample."""
    rate_tolerance: float = 20.0
    """Updates the learner may run ahead of or behind ``replay_ratio * inserts`` before one side waits."""
    shards: int = 1
    """Replay actors (>= 1; off-policy algorithms only). Each holds ``capacity / shards`` transitions and takes the
    pushes of the workers whose index modulo ``shards`` is its own; the learner asks them in proportion to their
    priority masses (``a2cper_dist.replay.shards``). For a cluster whose workers push more than one replay actor can
    take (docs/scaling.md); on one machine one is enough. It must divide ``worker.num_workers``, so that every shard
    gets the same share of the data."""


@dataclass(frozen=True)
class WorkerConfig:
    num_workers: int = 2
    """Env-worker actors (>= 1)."""
    envs_per_worker: int = 4
    """Env copies each worker steps together with one batched inference."""
    n_step: int = 3
    """Steps summed into one transition's return (>= 1)."""
    chunk_size: int = 32
    """Transitions per push to the replay."""
    max_restarts: int = 3
    """Times Ray restarts a dead env worker (with the newest weights) before it is retired."""
    min_workers: int = 1
    """The run stops with an error when fewer env workers than this are alive."""
    unhealthy_after_s: float = 30.0
    """A worker that has not answered the driver for this long is reported unhealthy (and not waited for)."""
    max_pushes_in_flight: int = 2
    """Pushes a worker may have unacknowledged before it waits."""
    vector_env: str = "sync"
    """How a worker steps its ``envs_per_worker`` copies: ``sync`` (one after another, in the worker's process) or
    ``async`` (each in a subprocess, all at once: for an env whose step waits, a simulator or a server; see
    docs/scaling.md)."""
    workers_per_process: int = 1
    """Env workers that share one Ray actor process, each stepping in its own thread (>= 1). Each Ray worker
    process costs CPU of its own whatever it runs (its core worker's threads, the wake-ups of its main thread):
    past a few workers per core, sharing a process (4, say) lets the env work fill the cores instead
    (docs/scaling.md). A shell of several asks for their ``resources.worker_cpus`` summed; a kill, crash or hang
    of the process restarts all of them (each counts it; these restarts count per process); a worker whose loop
    fails (its env raised) restarts alone in its thread, with ``max_restarts`` of its own; a retired one stops
    while the others go on."""
    startup_concurrency: int = 0
    """Ray worker processes the embedded cluster starts at once; 0 keeps Ray's default (the core count). Each
    process imports the package (the learner's also torch, about 2 s of CPU), so on a machine without idle
    cores a higher value starts them no faster (docs/scaling.md); a joined cluster (``--address``) keeps its
    own setting."""


@dataclass(frozen=True)
class BaselinesConfig:
    epsilon_start: float = 1.0
    """dqn: exploration rate at the first env step, in [0, 1]."""
    epsilon_end: float = 0.04
    """dqn: exploration rate after ``epsilon_decay_steps``, in [0, 1]."""
    epsilon_decay_steps: int = 8_000
    """dqn: env steps (over all workers) of the linear decay from ``epsilon_start`` to ``epsilon_end``."""
    value_coef: float = 0.5
    """reinforce, ac: weight of the value (baseline) loss (> 0)."""
    staleness: str = "none"
    """reinforce, ac, on Ray, where an episode spans many weight versions: ``none`` (the data counts as
    on-policy), ``ratio`` (each term weighted by ``min(learner.ratio_clip, pi/mu)`` from the behaviour
    probabilities each transition stores) or ``episode`` (each env of a worker adopts new weights at its
    own episode end)."""


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = 20
    """Greedy episodes per evaluation."""
    every_env_steps: int = 2_500
    """Env steps between evaluations."""
    seed_offset: int = 10_000
    """Part of the evaluation stream's key: the episodes' seeds are
    ``seeding.eval_seeds(run.seed, seed_offset, episodes)``."""
    max_episode_steps: int = 10_000
    """Cap on an evaluation episode's steps when the env has no time limit of its own (its
    ``max_episode_steps`` wins); episodes cut there are reported."""
    stop_early: bool = True
    """Stop an evaluation before the budget's end as soon as its mean can no longer reach the env's reward
    threshold (envs with a known step-reward bound: ``use.episodes.MAX_STEP_REWARD``); its row then has
    ``eval_stopped`` 1 and lower-bound ``eval_*`` values. "Solved" is always a whole evaluation's mean."""


@dataclass(frozen=True)
class CheckpointConfig:
    every_seconds: float = 300.0
    """Seconds between checkpoints (one is also written at the end and on Ctrl-C / SIGTERM); 0 disables them."""
    keep: int = 3
    """Complete checkpoints kept in RUN_DIR/checkpoints; older ones are deleted."""
    max_bytes: int = 4 * 1024**3
    """Largest checkpoint part read back (a file claiming more is refused before it is parsed)."""


@dataclass(frozen=True)
class ResourceConfig:
    learner_cpus: float = 1.0
    """Logical CPUs requested by the learner actor."""
    replay_cpus: float = 0.5
    """Logical CPUs requested by the replay actor."""
    worker_cpus: float = 0.25
    """Logical CPUs requested by each env worker."""
    learner_resources: Mapping[str, float] = field(default_factory=dict)
    """Custom Ray resources the learner needs (e.g. ``{"GPU": 1}``) to pin it to a node."""
    replay_resources: Mapping[str, float] = field(default_factory=dict)
    """Custom Ray resources the replay actor needs, to pin it to a node (e.g. the learner's)."""


@dataclass(frozen=True)
class Config:
    run: RunConfig = RunConfig()
    env: EnvConfig = EnvConfig()
    network: NetworkConfig = NetworkConfig()
    learner: LearnerConfig = LearnerConfig()
    replay: ReplayConfig = ReplayConfig()
    worker: WorkerConfig = WorkerConfig()
    baselines: BaselinesConfig = BaselinesConfig()
    eval: EvalConfig = EvalConfig()
    checkpoint: CheckpointConfig = CheckpointConfig()
    resources: ResourceConfig = ResourceConfig()

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {f.name: {k: _plain(v) for k, v in dataclasses.asdict(getattr(self, f.name)).items()}
                for f in fields(self)}


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return {k: _plain(x) for k, x in v.items()} if isinstance(v, Mapping) else v


SECTIONS: dict[str, type] = {
    "run": RunConfig,
    "env": EnvConfig,
    "network": NetworkConfig,
    "learner": LearnerConfig,
    "replay": ReplayConfig,
    "worker": WorkerConfig,
    "baselines": BaselinesConfig,
    "eval": EvalConfig,
    "checkpoint": CheckpointConfig,
    "resources": ResourceConfig,
}


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, read from its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[typing.cast(ast.Name, node.target).id] = " ".join(str(nxt.value.value).split())
    return docs


def describe() -> str:
    """Every section.field with its default and docstring, for ``--help``."""
    lines = []
    for name, cls in SECTIONS.items():
        docs = field_docs(cls)
        for f in fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            lines.append(f"  {name}.{f.name} = {_plain(default)!r}: {docs.get(f.name, '')}")
    return "\n".join(lines)


def _coerce(section: str, name: str, annotation: Any, value: Any) -> Any:
    where = f"{section}.{name}"
    kind = typing.get_origin(annotation) or annotation
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    if kind is int:
        if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                or int(value) != value):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if kind is tuple and section == "env" and name == "wrappers":
        return _wrappers(value)
    if kind in (Mapping, dict, collections.abc.Mapping):
        if not isinstance(value, Mapping) or not all(isinstance(v, (int, float)) for v in value.values()):
            raise ConfigError(f"{where} must be a mapping of resource names to numbers, got {value!r}")
        return {str(k): float(v) for k, v in value.items()}
    return value


def _wrappers(value: Any) -> tuple[dict[str, Any], ...]:
    """``env.wrappers`` as a tuple of ``{"name": str, "kwargs": dict}``, each name from ``ENV_WRAPPERS``."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"env.wrappers must be a list of {{name, kwargs}}, got {value!r}")
    out = []
    for i, item in enumerate(value):
        where = f"env.wrappers[{i}]"
        if not isinstance(item, Mapping) or not set(item) <= {"name", "kwargs"} or "name" not in item:
            raise ConfigError(f"{where} must be a mapping with a name and optional kwargs, got {item!r}")
        name, kwargs = item["name"], item.get("kwargs") or {}
        if name not in ENV_WRAPPERS:
            raise ConfigError(f"{where}: unknown wrapper {name!r} (known: {', '.join(ENV_WRAPPERS)})")
        if not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs):
            raise ConfigError(f"{where} ({name}): kwargs must be a mapping of argument names, got {kwargs!r}")
        out.append({"name": name, "kwargs": {k: _plain(v) for k, v in kwargs.items()}})
    return tuple(out)


def merge(cfg: Config, updates: Mapping[str, Any], origin: str) -> Config:
    """Applies ``{section: {field: value}}`` to ``cfg``, checking names and types."""
    if not isinstance(updates, Mapping):
        raise ConfigError(f"{origin}: expected a mapping of sections, got {type(updates).__name__}")
    sections = {}
    for section, values in updates.items():
        if section not in SECTIONS:
            raise ConfigError(f"{origin}: unknown config section {section!r} (known: {', '.join(SECTIONS)})")
        if values is None:
            continue
        if not isinstance(values, Mapping):
            raise ConfigError(f"{origin}: section {section!r} must be a mapping")
        cls = SECTIONS[section]
        hints = typing.get_type_hints(cls)
        known = {f.name for f in fields(cls)}
        changes = {}
        for name, value in values.items():
            if name not in known:
                raise ConfigError(f"{origin}: unknown config key {section}.{name} (known: {', '.join(sorted(known))})")
            changes[name] = _coerce(section, name, hints[name], value)
        sections[section] = replace(getattr(cfg, section), **changes)
    return replace(cfg, **sections)


def parse_override(text: str) -> dict[str, dict[str, Any]]:
    """``"learner.gamma=0.98"`` -> ``{"learner": {"gamma": 0.98}}`` (value parsed as YAML)."""
    key, sep, raw = text.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not section or not name:
        raise ConfigError(f"--set {text!r}: expected section.field=value, e.g. learner.gamma=0.98")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {text!r}: cannot parse value: {exc}") from None
    return {section: {name: value}}


def read_yaml(path: Path, error: type[Exception] = ConfigError, label: str | None = None) -> Any:
    """The YAML document in ``path`` (safe_load: plain data only), or ``error`` with a one-line message
    naming ``label`` (default: the path). Every file a user hands in (a config, a search space, a suite,
    a run's saved config) is read through here."""
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise error(f"{label or path}: not valid YAML: {' '.join(str(exc).split())}") from None


def load_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    return read_yaml(p) or {}


ALGOS = tuple(DEFAULTS)
"""The names ``a2cper_dist.algos`` registers (a test keeps the two equal)."""


def algo_defaults(algo: str) -> dict[str, dict[str, Any]]:
    """The config an algorithm starts from (``algo_defaults.DEFAULTS``); {} for an unknown name."""
    return DEFAULTS.get(algo, {})


def load(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Defaults, the algorithm's defaults, the YAML file (if any), then ``--set`` overrides; validated."""
    layers = [(load_yaml(path), str(path))] if path is not None else []
    layers += [(parse_override(text), "--set") for text in overrides]
    cfg = Config()
    for data, origin in layers:  # first pass: which algorithm?
        cfg = merge(cfg, data, origin)
    base = algo_defaults(cfg.run.algo)
    if base:
        cfg = merge(Config(), base, f"defaults of {cfg.run.algo}")
        for data, origin in layers:
            cfg = merge(cfg, data, origin)
    validate(cfg)
    return cfg


def _on_policy(algo: str) -> bool:
    return algo in ON_POLICY


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def validate(cfg: Config) -> None:
    """Range checks; each message names the field and the allowed range."""
    r, n, lr, rp, w, e, res = cfg.run, cfg.network, cfg.learner, cfg.replay, cfg.worker, cfg.eval, cfg.resources
    _check(r.algo in ALGOS, f"run.algo (--algo) must be one of {', '.join(ALGOS)}; got {r.algo!r}")
    _check(r.total_env_steps >= 1, f"run.total_env_steps must be >= 1, got {r.total_env_steps}")
    _check(cfg.env.image_high >= 0, f"env.image_high must be >= 0 (0: the Box's high), got {cfg.env.image_high}")
    _check(cfg.env.image_layout in ("auto", "hwc", "chw"),
           f"env.image_layout must be auto, hwc or chw, got {cfg.env.image_layout!r}")
    _check(n.encoder in ("attention", "mlp"), f"network.encoder must be 'attention' or 'mlp', got {n.encoder!r}")
    for name in ("d_model", "num_heads", "hidden"):
        _check(getattr(n, name) >= 1, f"network.{name} must be >= 1, got {getattr(n, name)}")
    _check(n.max_tokens >= 2, f"network.max_tokens must be >= 2 (attention needs two tokens), got {n.max_tokens}")
    _check(n.image_tokens >= 2, f"network.image_tokens must be >= 2 (attention needs two tokens), got {n.image_tokens}")
    _check(n.d_model % n.num_heads == 0, f"network.num_heads ({n.num_heads}) must divide network.d_model ({n.d_model})")
    _check(0.0 <= lr.gamma <= 1.0, f"learner.gamma must be in [0, 1], got {lr.gamma}")
    _check(lr.actor_lr > 0, f"learner.actor_lr must be > 0, got {lr.actor_lr}")
    _check(lr.critic_lr > 0, f"learner.critic_lr must be > 0, got {lr.critic_lr}")
    _check(lr.batch_size >= 1, f"learner.batch_size must be >= 1, got {lr.batch_size}")
    _check(lr.replay_ratio > 0, f"learner.replay_ratio must be > 0, got {lr.replay_ratio}")
    _check(0.0 < lr.tau <= 1.0, f"learner.tau must be in (0, 1], got {lr.tau}")
    _check(lr.target_update_period >= 1, f"learner.target_update_period must be >= 1, got {lr.target_update_period}")
    _check(lr.max_grad_norm >= 0, f"learner.max_grad_norm must be >= 0 (0 disables), got {lr.max_grad_norm}")
    _check(lr.entropy_coef >= 0, f"learner.entropy_coef must be >= 0, got {lr.entropy_coef}")
    _check(lr.critic_loss in ("huber", "mse"), f"learner.critic_loss must be 'huber' or 'mse', got {lr.critic_loss!r}")
    _check(lr.actor_loss in ("all_actions", "sampled"),
           f"learner.actor_loss must be 'all_actions' or 'sampled', got {lr.actor_loss!r}")
    _check(lr.ratio_clip > 0, f"learner.ratio_clip must be > 0, got {lr.ratio_clip}")
    _check(lr.publish_every >= 1, f"learner.publish_every must be >= 1, got {lr.publish_every}")
    _check(lr.batches_per_call >= 1, f"learner.batches_per_call must be >= 1, got {lr.batches_per_call}")
    _check(lr.device in ("auto", "cpu", "cuda"), f"learner.device must be 'auto', 'cpu' or 'cuda', got {lr.device!r}")
    _check(lr.torch_threads >= 1, f"learner.torch_threads must be >= 1, got {lr.torch_threads}")
    _check(lr.compile in ("auto", "eager", "blocking", "background"),
           f"learner.compile must be auto, eager, blocking or background, got {lr.compile!r}")
    _check(0 <= lr.malloc_mmap_threshold <= 2**31 - 1,
           f"learner.malloc_mmap_threshold must be in [0, 2**31 - 1] bytes, got {lr.malloc_mmap_threshold}")
    _check(rp.capacity >= 1, f"replay.capacity must be >= 1, got {rp.capacity}")
    _check(rp.alpha >= 0, f"replay.alpha must be >= 0, got {rp.alpha}")
    _check(0.0 <= rp.beta0 <= 1.0, f"replay.beta0 must be in [0, 1], got {rp.beta0}")
    _check(rp.eps > 0, f"replay.eps must be > 0, got {rp.eps}")
    _check(lr.batch_size <= rp.capacity,
           f"learner.batch_size ({lr.batch_size}) must be <= replay.capacity ({rp.capacity})")
    _check(lr.batch_size <= rp.min_size <= rp.capacity,
           f"replay.min_size ({rp.min_size}) must be in [learner.batch_size, replay.capacity] = "
           f"[{lr.batch_size}, {rp.capacity}]")
    if not _on_policy(r.algo):
        _check(rp.min_size <= r.total_env_steps,
               f"replay.min_size ({rp.min_size}) must be <= run.total_env_steps ({r.total_env_steps}): the learner "
               "waits for min_size transitions, at most one per env step, so this run would end with no update")
    _check(rp.shards >= 1, f"replay.shards must be >= 1, got {rp.shards}")
    if rp.shards > 1:
        _check(not _on_policy(r.algo), f"replay.shards ({rp.shards}) must be 1 for the on-policy algorithm {r.algo}, "
               "which has no replay")
        _check(w.num_workers % rp.shards == 0,
               f"replay.shards ({rp.shards}) must divide worker.num_workers ({w.num_workers}), so that every shard "
               "gets the same share of the data")
        # each shard's min_size as replay.shards.shard_config sets it
        _check(rp.capacity // rp.shards >= max(math.ceil(rp.min_size / rp.shards), lr.batch_size),
               f"replay.capacity ({rp.capacity}) split over replay.shards ({rp.shards}) leaves each shard fewer "
               f"slots than learner.batch_size ({lr.batch_size}) or its share of replay.min_size ({rp.min_size})")
    _check(rp.rate_tolerance >= lr.batches_per_call,
           f"replay.rate_tolerance ({rp.rate_tolerance}) must be >= learner.batches_per_call "
           f"({lr.batches_per_call}), or both sides could wait")
    _check(w.num_workers >= 1, f"worker.num_workers (--workers) must be >= 1, got {w.num_workers}")
    _check(w.envs_per_worker >= 1, f"worker.envs_per_worker (--envs-per-worker) must be >= 1, got {w.envs_per_worker}")
    _check(w.n_step >= 1, f"worker.n_step must be >= 1, got {w.n_step}")
    _check(w.max_restarts >= 0, f"worker.max_restarts must be >= 0, got {w.max_restarts}")
    _check(w.workers_per_process >= 1, f"worker.workers_per_process must be >= 1, got {w.workers_per_process}")
    _check(1 <= w.min_workers <= w.num_workers,
           f"worker.min_workers ({w.min_workers}) must be in [1, worker.num_workers] = [1, {w.num_workers}]")
    _check(w.unhealthy_after_s > 0, f"worker.unhealthy_after_s must be > 0, got {w.unhealthy_after_s}")
    _check(w.chunk_size >= 1, f"worker.chunk_size must be >= 1, got {w.chunk_size}")
    _check(w.max_pushes_in_flight >= 1, f"worker.max_pushes_in_flight must be >= 1, got {w.max_pushes_in_flight}")
    _check(w.vector_env in ("sync", "async"), f"worker.vector_env must be 'sync' or 'async', got {w.vector_env!r}")
    _check(w.startup_concurrency >= 0,
           f"worker.startup_concurrency must be >= 0 (0: Ray's default), got {w.startup_concurrency}")
    b = cfg.baselines
    for name in ("epsilon_start", "epsilon_end"):
        _check(0.0 <= getattr(b, name) <= 1.0, f"baselines.{name} must be in [0, 1], got {getattr(b, name)}")
    _check(b.epsilon_decay_steps >= 0, f"baselines.epsilon_decay_steps must be >= 0, got {b.epsilon_decay_steps}")
    _check(b.value_coef > 0, f"baselines.value_coef must be > 0, got {b.value_coef}")
    _check(b.staleness in ("none", "ratio", "episode"),
           f"baselines.staleness must be none, ratio or episode, got {b.staleness!r}")
    _check(e.episodes >= 1, f"eval.episodes must be >= 1, got {e.episodes}")
    _check(e.every_env_steps >= 1, f"eval.every_env_steps must be >= 1, got {e.every_env_steps}")
    _check(e.max_episode_steps >= 1, f"eval.max_episode_steps must be >= 1, got {e.max_episode_steps}")
    ck = cfg.checkpoint
    _check(ck.every_seconds >= 0, f"checkpoint.every_seconds must be >= 0 (0 disables), got {ck.every_seconds}")
    _check(ck.keep >= 1, f"checkpoint.keep must be >= 1, got {ck.keep}")
    _check(ck.max_bytes >= 1024, f"checkpoint.max_bytes must be >= 1024, got {ck.max_bytes}")
    for name in ("learner_cpus", "replay_cpus", "worker_cpus"):
        _check(getattr(res, name) >= 0, f"resources.{name} must be >= 0, got {getattr(res, name)}")


def default_yaml() -> str:
    """``configs/default.yaml``: every field with its default and docstring (``python -m a2cper_dist.config``)."""
    lines = ["# Every config field with its default. Precedence: these defaults < configs/<env>.yaml (or --config)",
             "# < launch flags (--env, --workers, --seed, ...) < --set section.field=value.",
             "# Written by `python -m a2cper_dist.config > configs/default.yaml`.", ""]
    cfg = Config()
    for name, cls in SECTIONS.items():
        lines.append(f"{name}:")
        docs = field_docs(cls)
        for f in fields(cls):
            value = yaml.safe_dump(_plain(getattr(getattr(cfg, name), f.name)), default_flow_style=True).strip()
            value = value.removesuffix("\n...").removesuffix("...").strip()
            lines.append(f"  {f.name}: {value}  # {docs[f.name].replace('``', '')}")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--algo":
        print(yaml.safe_dump(load(None, [f"run.algo={sys.argv[2]}"]).to_dict(), sort_keys=False), end="")
    else:
        print(default_yaml(), end="")
