"""What an env worker needs of ``run.algo``, without torch: its behaviour policy and the n of its returns.

The plug-ins (``base``, ``dqn``, ...) are torch classes. An env worker acts in numpy
(``nn.numpy_net``) and its process never imports torch (start-up: issue 21), so the two facts
it needs of an algorithm sit here, as ``defaults`` holds the ones ``config`` needs.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from a2cper_dist.config import Config
from a2cper_dist.nn.numpy_maths import linear_schedule
from a2cper_dist.nn.numpy_net import softmax
from a2cper_dist.runtime.envs import EnvError, EnvInfo

Behaviour = Callable[[np.ndarray, float], np.ndarray]
"""(acting-network outputs [E, A], the run's env steps so far) -> action probabilities [E, A] float64."""


def softmax_behaviour(outputs: np.ndarray, env_steps: float) -> np.ndarray:
    """An actor's policy: the softmax of its logits."""
    return softmax(outputs)


def epsilon_greedy_probs(q: np.ndarray, epsilon: float) -> np.ndarray:
    """[E, A] values -> [E, A] float64 probabilities: ``epsilon / A`` each, plus ``1 - epsilon`` on the argmax."""
    probs = np.full(q.shape, epsilon / q.shape[-1])
    probs[np.arange(len(q)), q.argmax(axis=-1)] += 1.0 - epsilon
    return probs


def epsilon_at(start: float, end: float, decay_steps: int, env_steps: float) -> float:
    return linear_schedule(start, end, decay_steps, env_steps)


def behaviour(cfg: Config) -> Behaviour:
    """DQN: epsilon-greedy over its Q-values, annealed linearly over env steps; the others: their actor's softmax."""
    if cfg.run.algo == "dqn":
        b = cfg.baselines
        return lambda q, env_steps: epsilon_greedy_probs(
            q, epsilon_at(b.epsilon_start, b.epsilon_end, b.epsilon_decay_steps, env_steps))
    return softmax_behaviour


def n_step(cfg: Config, info: EnvInfo) -> int:
    """The n of the returns the env workers build: REINFORCE's run to the env's time limit (Monte-Carlo);
    the others' are ``worker.n_step``.

    Raises:
        EnvError: REINFORCE on an env without a time limit.
    """
    if cfg.run.algo != "reinforce":
        return cfg.worker.n_step
    if info.max_episode_steps is None:
        raise EnvError(f"{info.env_id} has no time limit; REINFORCE's Monte-Carlo returns need episodes that end "
                       "(wrap it in a TimeLimit, or use --algo ac)")
    return info.max_episode_steps
