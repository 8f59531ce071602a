"""Building the networks for an env, and acting with an actor copy. No Ray."""

from __future__ import annotations

import os
from typing import TypeGuard, cast

import numpy as np
import torch

from a2cper_dist.config import Config, ConfigError, NetworkConfig
from a2cper_dist.nn import forms
from a2cper_dist.nn.features import row_bytes
from a2cper_dist.nn.networks import (
    STEM_CHANNELS,
    Actor,
    AttentionEncoder,
    DiscreteHead,
    Image,
    MLPEncoder,
    QCritic,
    ValueCritic,
    categorical,
    image_of,
    make_encoder,
    num_tokens,
    parts,
)
from a2cper_dist.nn.numpy_net import NumpyNetwork, ProbsFn, Sampler


def build_actor(cfg: NetworkConfig, obs_dim: int, num_actions: int) -> Actor:
    encoder = _encoder(cfg, obs_dim)
    return Actor(encoder, num_actions)


def build_critic(cfg: NetworkConfig, obs_dim: int, num_actions: int) -> QCritic:
    return QCritic(_encoder(cfg, obs_dim), num_actions)


def build_value(cfg: NetworkConfig, obs_dim: int) -> ValueCritic:
    return ValueCritic(_encoder(cfg, obs_dim))


def _encoder(cfg: NetworkConfig, obs_dim: int) -> torch.nn.Module:
    kind = cfg.encoder
    if kind == "attention" and obs_dim < 2 and not categorical(obs_dim):
        raise ValueError("the attention encoder needs at least 2 observation features; set network.encoder=mlp")
    return make_encoder(kind, obs_dim, cfg.d_model, cfg.num_heads, cfg.hidden, cfg.max_tokens, cfg.image_tokens)


MEMORY_SHARE = 0.8
"""Share of this machine's memory that the learner and the replay together may plan to use."""


def encoder_floats(net: NetworkConfig, obs_dim: int) -> tuple[int, int]:
    """(floats of activations per sample, floats of parameter-only constants) of one network's forward.

    A rough count (within a small factor of what torch allocates, as ``bench.run``'s memory rows
    show): tokens, projections, scores and probabilities for the attention, the layers for the MLP,
    the scaled image and the stem's first feature map for an image.
    """
    image = image_of(obs_dim)
    if net.encoder != "attention":
        return 4 * net.hidden + obs_dim, 0
    d, h = net.d_model, net.num_heads
    if image is not None:
        t = num_tokens(obs_dim, net.max_tokens, net.image_tokens)
        stem = 2 * obs_dim + 3 * image.height * image.width * STEM_CHANNELS
        return stem + 10 * t * d + 3 * h * t * t + 2 * net.hidden, 0
    t = num_tokens(obs_dim, net.max_tokens, net.image_tokens)
    if t == obs_dim and obs_dim <= forms.BILINEAR_MAX_TOKENS and not parts(obs_dim):  # the bilinear form
        return (obs_dim + 1) ** 2 + 4 * obs_dim * obs_dim * h + 4 * obs_dim * d + 2 * net.hidden, \
            3 * (obs_dim + 1) ** 2 * obs_dim * obs_dim * h
    stems = sum(2 * p.width + 3 * im.height * im.width * STEM_CHANNELS  # a Dict's image parts, as an image's stem
                for p in parts(obs_dim) if (im := image_of(p.features)) is not None)
    return stems + 10 * t * d + 3 * h * t * t + obs_dim + 2 * net.hidden, 3 * obs_dim * d


def replay_bytes_per_transition(obs_dim: int, num_actions: int) -> int:
    """Bytes one stored transition takes: two observations (``features.row_bytes``: an image's uint8 values, a
    quarter of float32's), the behaviour probabilities, and six scalars with the sum-tree's leaf and generation."""
    return 2 * row_bytes(obs_dim) + 4 * (num_actions + 6)


def planned_bytes(cfg: Config, obs_dim: int, num_actions: int) -> dict[str, int]:
    """Bytes the learner (two networks, their targets, gradients and Adam; one batch's activations kept for the
    backward and one call's targets) and the replay's storage are planned to need for this observation width."""
    with torch.device("meta"):
        params = sum(p.numel() for p in build_actor(cfg.network, obs_dim, num_actions).parameters())
    per_sample, consts = encoder_floats(cfg.network, obs_dim)
    lc = cfg.learner
    samples = 2 * lc.batch_size + lc.batch_size * lc.batches_per_call
    learner = 4 * (10 * params + 2 * consts + 2 * per_sample * samples)
    replay = cfg.replay.capacity * replay_bytes_per_transition(obs_dim, num_actions)
    return {"learner": learner, "replay": replay}


def machine_bytes() -> int | None:
    """This machine's physical memory (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_network(cfg: Config, obs_dim: int, num_actions: int, available: int | None = None,
                  mlp_hint: str = "set network.encoder=mlp") -> None:
    """Refuses, before anything starts, a network this observation cannot have or this machine cannot hold.

    Raises:
        ConfigError: one line naming the shape, the need and the fields to change.
    """
    net = cfg.network
    if net.encoder == "attention" and obs_dim < 2 and not categorical(obs_dim):
        raise ConfigError(f"{cfg.run.env_id} has a single observation feature; attention needs two or more tokens: "
                          f"{mlp_hint}")
    available = machine_bytes() if available is None else available
    need = planned_bytes(cfg, obs_dim, num_actions)
    if available is not None and sum(need.values()) > MEMORY_SHARE * available:
        gib = 2.0 ** 30
        raise ConfigError(
            f"{cfg.run.env_id}: {_shape(obs_dim)} need about {need['learner'] / gib:.1f} GiB for the "
            f"learner and {need['replay'] / gib:.1f} GiB for the replay, more than {MEMORY_SHARE:.0%} of this "
            f"machine's {available / gib:.1f} GiB: lower {_tokens_field(cfg, obs_dim)}, network.d_model "
            f"({net.d_model}), learner.batch_size ({cfg.learner.batch_size}) or replay.capacity "
            f"({cfg.replay.capacity})")


def _tokens_field(cfg: Config, obs_dim: int) -> str:
    if image_of(obs_dim) is None:
        return f"network.max_tokens ({cfg.network.max_tokens})"
    return f"network.image_tokens ({cfg.network.image_tokens})"


def _shape(obs_dim: int) -> str:
    image = image_of(obs_dim)
    if image is None:
        return f"{obs_dim} observation features"
    return f"{image.height}x{image.width}x{image.channels} image observations"


def state_to_numpy(module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def load_numpy_state(module: torch.nn.Module, state: dict[str, np.ndarray]) -> None:
    module.load_state_dict({k: torch.tensor(v) for k, v in state.items()})  # copies: Ray arrays are read-only


def acting_params(module: DiscreteHead) -> dict[str, torch.Tensor]:
    """The module's parameters as ``forms`` takes them: a leading N = 1, each ``FUSED`` group as one tensor."""
    params = {k: v.detach().unsqueeze(0) for k, v in module.named_parameters()}
    groups = {g: names for g, names in forms.FUSED.items() if all(n in params for n in names)}
    members = {n for names in groups.values() for n in names}
    fused = {g: torch.cat([params[n] for n in names], 1) for g, names in groups.items()}
    return {**{k: v for k, v in params.items() if k not in members}, **fused}


def has_fast_form(module: torch.nn.Module) -> TypeGuard[DiscreteHead]:
    """An actor or Q-network whose encoder ``forms`` knows (so its acting runs ``forms``'s code)."""
    return isinstance(module, DiscreteHead) and isinstance(module.encoder, (AttentionEncoder, MLPEncoder))


def encoder_kind(module: DiscreteHead) -> tuple[str, int]:
    """(``attention`` or ``mlp``, heads) of a ``has_fast_form`` module."""
    if isinstance(module.encoder, AttentionEncoder):
        return "attention", module.encoder.attention.num_heads
    return "mlp", 1


def encoder_image(module: DiscreteHead) -> Image | tuple[Image | None, ...] | None:
    """What a ``has_fast_form`` module's stems read (``features.stem_images``): its observations' image, a Dict's
    part images, or None."""
    return cast("Image | tuple[Image | None, ...] | None", module.encoder.image)


def prepared_params(module: DiscreteHead, num_features: int, form: str | None = None) -> dict[str, torch.Tensor]:
    """``forms.prepare`` of the module's weights (torch, N = 1): the constants of the form that acts."""
    encoder, heads = encoder_kind(module)
    with torch.inference_mode():
        return forms.prepare(acting_params(module), encoder, heads, num_features, form)


def numpy_form(module: torch.nn.Module, num_features: int) -> dict[str, np.ndarray] | None:
    """``prepared_params`` as numpy copies: what ``numpy_net`` acts with, published with each weights version
    (``Weights.acting``) so that the workers need no torch. None for a module ``forms`` does not know."""
    if not has_fast_form(module):
        return None
    return {k: v.cpu().numpy().copy() for k, v in prepared_params(module, num_features).items()}  # not views of weights


class ActingForm(torch.nn.Module):
    """The acting network as a torch module that runs ``forms``'s code from fixed constants: what the workers
    compute, traced for the ONNX export. [B, F] -> [B, A]."""

    def __init__(self, module: DiscreteHead, num_features: int) -> None:
        super().__init__()
        self.encoder, self.num_heads = encoder_kind(module)
        self.image = encoder_image(module)
        self.names = []
        for name, t in prepared_params(module, num_features).items():
            self.register_buffer(name.replace(".", "__"), t.clone())
            self.names.append(name)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        p = {name: getattr(self, name.replace(".", "__")) for name in self.names}
        return forms.forward(forms.TORCH, obs, p, self.encoder, self.num_heads, image=self.image)[0]


class ActingPolicy(Sampler):
    """A torch acting network for batched inference: samples actions or acts greedily (``Sampler``).

    An actor or Q-network (``DiscreteHead``) runs as numpy (``numpy_net``) from ``forms``'s
    constants, computed once per weights version (``load``): the form the learner trains, the
    workers act with and the export writes. Any other module runs through torch.
    """

    def __init__(self, actor: torch.nn.Module, seed: int, probs_fn: ProbsFn | None = None) -> None:
        super().__init__(seed, probs_fn)
        self.actor = actor.eval()
        self._head: DiscreteHead | None = actor if has_fast_form(actor) else None
        self._net: NumpyNetwork | None = None

    def load(self, state: dict[str, np.ndarray]) -> None:
        """New weights (numpy arrays, as published)."""
        load_numpy_state(self.actor, state)
        self._net = None

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        if self._head is None:
            with torch.inference_mode():
                return self.actor(torch.from_numpy(obs)).numpy()
        return self._network(obs.shape[1])(obs)

    def _network(self, num_features: int) -> NumpyNetwork:
        if self._net is None:
            assert self._head is not None
            prepared = numpy_form(self._head, num_features)
            assert prepared is not None
            self._net = NumpyNetwork(prepared, *encoder_kind(self._head), image=encoder_image(self._head))
        return self._net

    def attention(self, obs: np.ndarray) -> np.ndarray:
        """[E, F] -> [E, H, T, T]: the attention weights of the form that acts (query x key).

        Raises:
            ValueError: the network has no attention encoder.
        """
        if self._head is None or encoder_kind(self._head)[0] != "attention":
            raise ValueError("this network has no attention encoder (network.encoder is mlp): there is no attention "
                             "to show")
        return self._network(obs.shape[1]).attention(obs)
