"""Building the networks for an env, and acting with an actor copy. No Ray."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn import stacked
from a2cper_dist.nn.networks import (
    Actor,
    AttentionEncoder,
    DiscreteHead,
    MLPEncoder,
    QCritic,
    ValueCritic,
    make_encoder,
)
from a2cper_dist.nn.numpy_net import NumpyNetwork, softmax


def build_actor(cfg: NetworkConfig, obs_dim: int, num_actions: int) -> Actor:
    encoder = _encoder(cfg, obs_dim)
    return Actor(encoder, num_actions)


def build_critic(cfg: NetworkConfig, obs_dim: int, num_actions: int) -> QCritic:
    return QCritic(_encoder(cfg, obs_dim), num_actions)


def build_value(cfg: NetworkConfig, obs_dim: int) -> ValueCritic:
    return ValueCritic(_encoder(cfg, obs_dim))


def _encoder(cfg: NetworkConfig, obs_dim: int) -> torch.nn.Module:
    kind = cfg.encoder
    if kind == "attention" and obs_dim < 2:
        raise ValueError("the attention encoder needs at least 2 observation features; set network.encoder=mlp")
    return make_encoder(kind, obs_dim, cfg.d_model, cfg.num_heads, cfg.hidden)


def state_to_numpy(module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def load_numpy_state(module: torch.nn.Module, state: dict[str, np.ndarray]) -> None:
    module.load_state_dict({k: torch.tensor(v) for k, v in state.items()})  # copies: Ray arrays are read-only


ProbsFn = Callable[[torch.Tensor], torch.Tensor]
"""Maps the acting network's outputs [E, A] to action probabilities [E, A]."""


def softmax_probs(outputs: torch.Tensor) -> torch.Tensor:
    return outputs.softmax(dim=-1)


class ActingPolicy:
    """A copy of the acting network for batched inference: samples actions or acts greedily.

    ``probs_fn`` turns the network's outputs into the behaviour policy: by default (None) a
    softmax over an actor's logits, or for example epsilon-greedy over a Q-network's values
    (DQN). Greedy acting takes the argmax of the outputs either way. An actor or Q-network
    (``DiscreteHead``) runs as numpy (``numpy_net``) from ``stacked``'s constants, computed once
    per weights version (``load``); any other module runs through torch.
    """

    def __init__(self, actor: torch.nn.Module, seed: int, probs_fn: ProbsFn | None = None) -> None:
        self.actor = actor.eval()
        self.rng = np.random.default_rng(seed)
        self.probs_fn = probs_fn
        self._fast = isinstance(actor, DiscreteHead) and isinstance(actor.encoder, (AttentionEncoder, MLPEncoder))
        self._net: NumpyNetwork | None = None

    def load(self, state: dict[str, np.ndarray]) -> None:
        """New weights (numpy arrays, as published)."""
        load_numpy_state(self.actor, state)
        self._net = None

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """[E, F] -> the network's outputs [E, A] (float32)."""
        if not self._fast:
            with torch.inference_mode():
                return self.actor(torch.from_numpy(obs)).numpy()
        if self._net is None:
            encoder = "attention" if isinstance(self.actor.encoder, AttentionEncoder) else "mlp"
            heads = self.actor.encoder.attention.num_heads if encoder == "attention" else 1
            with torch.inference_mode():
                params = {k: v.detach().unsqueeze(0) for k, v in self.actor.named_parameters()}
                fused = {g: torch.cat([params[n] for n in names], 1) for g, names in stacked.FUSED.items()
                         if all(n in params for n in names)}
                prepared = stacked.prepare({**params, **fused}, encoder, heads)
            self._net = NumpyNetwork({k: v[0].numpy() for k, v in prepared.items()}, encoder)
        return self._net(obs)

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """[E, F] -> [E, A] float64 action probabilities."""
        out = self.outputs(obs)
        if self.probs_fn is None:
            return softmax(out)
        with torch.inference_mode():
            return self.probs_fn(torch.from_numpy(out)).double().numpy()

    def sample(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns actions [E] int64 and the behaviour distribution mu(.|s) [E, A] float32."""
        p = self.probs(obs)
        cum = np.cumsum(p, axis=1)
        u = self.rng.random((p.shape[0], 1)) * cum[:, -1:]
        actions = np.minimum((cum <= u).sum(axis=1), p.shape[1] - 1)
        return actions, p.astype(np.float32)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        return self.outputs(obs).argmax(axis=-1)
