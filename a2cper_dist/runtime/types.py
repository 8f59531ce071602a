"""The data that crosses between actors: named tuples of numpy arrays."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import torch


class TransitionBatch(NamedTuple):
    """N n-step transitions, as a worker pushes them to the replay.

    obs, next_obs: [N, F] float32, encoded observations (an image's: uint8, which the networks scale).
    action: [N] int64.
    reward: [N] float32, discounted sum of up to n rewards.
    discount: [N] float32, ``gamma ** h`` for the h steps actually taken.
    terminated: [N] float32, 1.0 when the episode terminated inside those steps
        (a time-limit truncation is 0.0: it still bootstraps).
    behaviour_probs: [N, A] float32, mu(.|s) of the policy that acted (ACER's bias
        correction needs every action's; mu(a|s) is ``behaviour_probs[i, action[i]]``).
    """

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    discount: np.ndarray
    terminated: np.ndarray
    behaviour_probs: np.ndarray

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.action.shape[0])

    @staticmethod
    def concat(batches: list[TransitionBatch]) -> TransitionBatch:
        return TransitionBatch(*(np.concatenate(parts) for parts in zip(*batches)))

    def slice(self, start: int, stop: int) -> TransitionBatch:
        return TransitionBatch(*(a[start:stop] for a in self))

    def with_obs(self, obs, next_obs):  # type: ignore[no-untyped-def]  # arrays here, tensors on the learner
        """The same batch with other observations (``_replace`` cannot: ``__len__`` counts transitions)."""
        return type(self)(obs, self.action, self.reward, next_obs, self.discount, self.terminated,
                          self.behaviour_probs)


if TYPE_CHECKING:
    class TensorBatch(NamedTuple):
        """For the type checker: a ``TransitionBatch`` whose fields are torch tensors (on the learner)."""

        obs: torch.Tensor
        action: torch.Tensor
        reward: torch.Tensor
        next_obs: torch.Tensor
        discount: torch.Tensor
        terminated: torch.Tensor
        behaviour_probs: torch.Tensor

        def with_obs(self, obs: torch.Tensor, next_obs: torch.Tensor) -> TensorBatch: ...
else:
    TensorBatch = TransitionBatch  # one class at run time: the learner fills it with tensors


class SampledBatch(NamedTuple):
    """K prioritized batches of B transitions each, fetched in one replay call.

    data: TransitionBatch whose arrays are [K, B, ...].
    indices: [K, B] int64 replay slots.
    generations: [K, B] int64 insert counters of those slots (to drop stale priority updates).
    weights: [K, B] float32 importance weights, max 1 within each batch.
    mass: the store's priority mass when it sampled them (0 where it has none): how the learner weighs replay
    shards (``replay.shards.ShardPicker``).
    """

    data: TransitionBatch
    indices: np.ndarray
    generations: np.ndarray
    weights: np.ndarray
    mass: float = 0.0


class Weights(NamedTuple):
    """A published actor: ``version`` counts publications, ``updates`` is the learner's count then."""

    version: int
    updates: int
    state: dict[str, np.ndarray]
    """The acting network's state dict (what the driver evaluates and checkpoints keep)."""
    published_at: float = 0.0
    """Wall-clock time (``time.time()``) it was published (0.0: never): the workers' adoption lag counts from it."""
    acting: dict[str, np.ndarray] | None = None
    """The same network as the workers run it: ``forms.prepare``'s arrays (``nn.policy.numpy_form``), computed
    once per version by the learner, so that the workers act in numpy and never import torch. None: not
    computed (a network ``forms`` does not know), which a worker refuses."""


class EpisodeStats(NamedTuple):
    """What a worker reports between two polls."""

    env_steps: int
    episodes: int
    returns: list[float]
    lengths: list[int]
    weights_version: int
    weights_updates: int
    rejected: int = 0
    """Transitions dropped because an observation or reward was NaN or infinite."""
    first_step_at: float = 0.0
    """Wall-clock time (``time.time()``) of this worker's first env step; 0.0 before it."""
    adoptions: tuple[tuple[int, float], ...] = ()
    """(weights version, seconds from its publication to this worker acting with it) of each adoption since the
    previous stats call (a reader that may see one call's twice keeps only versions newer than it saw)."""
