"""The Python API: ``train`` runs what ``python -m a2cper_dist.launch`` runs; ``load_policy`` loads what it wrote.

    from a2cper_dist import train, load_policy

    summary = train("CartPole-v1", workers=2, total_env_steps=20_000, learner={"gamma": 0.98})
    policy = load_policy(summary["run_dir"])
    action = policy.act(obs)                    # one observation -> one action
    actions = policy.act(batch_of_obs)          # [B, ...] -> [B]
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import yaml

from a2cper_dist import config as config_mod
from a2cper_dist.config import ConfigError, RunConfig
from a2cper_dist.use.trained import TrainedPolicy

RUN_FIELDS = tuple(f.name for f in fields(RunConfig))
"""Keyword arguments of ``train`` that set a ``run`` field directly (``seed=1``, ``algo="dqn"``, ...)."""


def _yaml_value(value: Any) -> str:
    text = yaml.safe_dump(dict(value) if isinstance(value, Mapping) else value, default_flow_style=True).strip()
    return text.removesuffix("...").strip()


def overrides_from(config_overrides: Mapping[str, Any]) -> list[str]:
    """``train``'s keyword arguments as ``--set section.field=value`` strings.

    A keyword is a ``run`` field (``seed=1``), a section with a mapping of its fields
    (``learner={"gamma": 0.98}``), or ``section__field`` (``learner__gamma=0.98``).

    Raises:
        ConfigError: a keyword that is none of these.
    """
    out = []
    for key, value in config_overrides.items():
        if key in RUN_FIELDS:
            out.append(f"run.{key}={_yaml_value(value)}")
        elif key in config_mod.SECTIONS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"train({key}=...): expected a mapping of {key} fields, got {type(value).__name__}")
            out += [f"{key}.{name}={_yaml_value(v)}" for name, v in value.items()]
        elif "__" in key and key.split("__", 1)[0] in config_mod.SECTIONS:
            section, name = key.split("__", 1)
            out.append(f"{section}.{name}={_yaml_value(value)}")
        else:
            raise ConfigError(f"train(): unknown keyword {key!r}; use a run field ({', '.join(RUN_FIELDS)}), a section "
                              f"mapping ({', '.join(config_mod.SECTIONS)}) or section__field")
    return out


def train(env_id: str = "CartPole-v1", workers: int = 2, *, run_dir: str | Path | None = None,
          config: str | Path | None = None, address: str | None = None, tensorboard: bool = False,
          metrics_port: int = 0, echo: Callable[[str], None] = print, **config_overrides: Any) -> dict[str, Any]:
    """Trains as ``python -m a2cper_dist.launch --env ENV_ID --workers WORKERS`` does, and returns the summary.

    The config is resolved the same way: defaults < the algorithm's < ``configs/<env>.yaml``
    (or ``config``) < these arguments. Progress lines go to ``echo``.

    Args:
        env_id: gymnasium id, or ``module:EnvId``.
        workers: env-worker actors.
        run_dir: where the run writes its files (default ``runs/<env>-<timestamp>``).
        config: a YAML config file instead of ``configs/<env>.yaml``.
        address: join this Ray cluster instead of starting an embedded Ray.
        tensorboard: also log to ``RUN_DIR/tensorboard`` (the tensorboard extra).
        metrics_port: the Prometheus endpoint's port; 0 (the default here) serves none.
        echo: receives each line the run prints.
        **config_overrides: ``seed=1``, ``total_env_steps=20_000``, ``in_process=True`` (any ``run`` field),
            ``learner={"gamma": 0.98}`` (a section) or ``learner__gamma=0.98``.

    Returns:
        What the run writes to ``summary.json``, plus ``run_dir``.

    Raises:
        ConfigError: an unknown or out-of-range setting.
        EnvError: an env it cannot train on.
    """
    from a2cper_dist import launch
    from a2cper_dist.runtime import netaddr
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env

    argv = ["--env", env_id, "--workers", str(workers)]
    argv += ["--config", str(config)] if config is not None else []
    argv += [x for text in overrides_from(config_overrides) for x in ("--set", text)]
    args = launch.build_parser().parse_args(argv)
    cfg, _ = launch.resolve_config(args)
    info = check_env(cfg.run.env_id, cfg.env)
    launch.check_run(cfg, info, address=address, tensorboard=tensorboard, mlp_hint="pass network={'encoder': 'mlp'}")
    path = Path(run_dir) if run_dir is not None else launch.default_run_dir(cfg.run.env_id)
    node_ip = netaddr.node_ip(None, embedded=address is None and not cfg.run.in_process, echo=echo)
    summary = Driver(cfg, info, path, address=address, node_ip=node_ip, launched_at=time.time(),
                     metrics_port=metrics_port, echo=echo,
                     tensorboard_dir=path / "tensorboard" if tensorboard else None).run()
    return {**summary, "run_dir": str(path)}


def load_policy(run_dir_or_checkpoint: str | Path, checkpoint: str = "latest", seed: int = 0, *,
                env_id: str | None = None, trust_env_module: bool = False) -> TrainedPolicy:
    """Loads a trained acting network as a ``TrainedPolicy`` (``policy.act(obs, deterministic=True)``).

    Args:
        run_dir_or_checkpoint: a run directory, or a checkpoint in one (a ``ckpt-*`` directory,
            ``checkpoints/best`` or an ``acting.pt``).
        checkpoint: for a run directory, ``latest`` (the newest rolling checkpoint) or ``best`` (the
            acting network at the run's highest greedy evaluation).
        seed: seed of ``act(..., deterministic=False)``'s sampling.
        env_id: the env as you name it (``module:EnvId`` imports ``module``); default: the run's.
        trust_env_module: import the module that the run's env id (``module:EnvId``) names. Without it
            (or ``env_id``) such a module is imported only if it already is: a run directory is data.

    Raises:
        CheckpointError: no checkpoint there, a damaged one, one that does not fit its config, or an
            env module neither named nor trusted.
    """
    from a2cper_dist.use import trained

    return TrainedPolicy(trained.load(run_dir_or_checkpoint, checkpoint, env_id=env_id,
                                      trust_env_module=trust_env_module), seed=seed)
