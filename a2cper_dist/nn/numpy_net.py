"""The acting network's forward in numpy, and the policy over it: what an env worker runs once per step.

A step's forward is a few small arrays (E envs x F features); torch spends several
microseconds of dispatch on each of its ~20 ops, numpy about one. The maths is ``forms``'s,
the same code the learner and the ONNX export run, in the numpy namespace, from the constants
``forms.prepare`` computes once per weights version (``tests/unit/test_attention_forms.py``
checks it against the modules). The learner computes them and publishes them as numpy arrays
(``Weights.acting``), so this module and the workers that use it never import torch (nor Ray).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from a2cper_dist.nn import forms
from a2cper_dist.nn.features import Image


class NumpyNetwork:
    """``networks.DiscreteHead`` (attention or mlp encoder) as numpy, for one network.

    Args:
        prepared: ``forms.prepare``'s output as numpy arrays, each with its leading N = 1.
        encoder: ``attention`` or ``mlp``.
        num_heads: the attention's heads.
        form: the attention's form (default: ``forms.choose_form``'s).
        image: ``features.stem_images``: the observation's ``Features.image`` (its rows are then uint8), a Dict's
            part images (rows uint8 or float32: ``features.obs_dtype``), or None.
    """

    def __init__(self, prepared: Mapping[str, np.ndarray], encoder: str, num_heads: int = 1,
                 form: str | None = None, image: Image | tuple[Image | None, ...] | None = None) -> None:
        self.p = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in prepared.items()}
        self.encoder, self.num_heads, self.form, self.image = encoder, num_heads, form, image

    def _rows(self, x: np.ndarray) -> np.ndarray:
        """The rows as the forms read them: an image's, and a Dict's uint8 ones (``features.obs_dtype``), as they
        come (the forms scale or index them: no float copy per step); any other as float32."""
        x = np.asarray(x)
        if isinstance(self.image, Image) or (self.image is not None and x.dtype == np.uint8):
            return x
        return np.asarray(x, np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """[E, F] float32 (an image: uint8) -> outputs [E, A] float32."""
        return forms.forward(forms.NUMPY, self._rows(x), self.p, self.encoder, self.num_heads, self.form,
                             self.image)[0]

    def attention(self, x: np.ndarray) -> np.ndarray:
        """[E, F] -> the attention weights [E, H, T_query, T_key] of the form that acts."""
        if self.encoder != "attention":
            raise ValueError("this network has no attention encoder (network.encoder is mlp): there is no attention "
                             "to show")
        _, probs = forms.attention_encoder(forms.NUMPY, self._rows(x), forms.encoder_params(self.p), self.num_heads,
                                           self.form, want_probs=True, image=self.image)
        return probs[0]


def softmax(logits: np.ndarray) -> np.ndarray:
    """[E, A] -> [E, A] float64 probabilities."""
    z = logits.astype(np.float64)
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


ProbsFn = Callable[[np.ndarray], np.ndarray]
"""Maps the acting network's outputs [E, A] to action probabilities [E, A]."""


class Sampler:
    """Actions from a network's outputs: sampled from the behaviour policy, or greedy (their argmax).

    ``probs_fn`` turns the outputs into the behaviour policy: by default (None) a softmax over an
    actor's logits, or for example epsilon-greedy over a Q-network's values (DQN). A subclass says
    what the outputs are (``outputs``).
    """

    def __init__(self, seed: int, probs_fn: ProbsFn | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.probs_fn = probs_fn

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """[E, F] -> the network's outputs [E, A] (float32)."""
        raise NotImplementedError

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """[E, F] -> [E, A] float64 action probabilities."""
        out = self.outputs(obs)
        return softmax(out) if self.probs_fn is None else np.asarray(self.probs_fn(out), np.float64)

    def sample(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns actions [E] int64 and the behaviour distribution mu(.|s) [E, A] float32."""
        p = self.probs(obs)
        cum = np.cumsum(p, axis=1)
        u = self.rng.random((p.shape[0], 1)) * cum[:, -1:]
        actions = np.minimum((cum <= u).sum(axis=1), p.shape[1] - 1)
        return actions, p.astype(np.float32)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        return self.outputs(obs).argmax(axis=-1)


class NumpyPolicy(Sampler):
    """An env worker's acting network: a ``NumpyNetwork`` over the arrays a weights version carries.

    Before its first ``load`` its outputs are all 0 (uniform under the softmax). The loops load the
    newest weights before a worker's first step, so only a worker stepped by hand acts so.

    Args:
        encoder, num_heads: as ``NumpyNetwork``'s.
        num_actions: A.
        seed, probs_fn: as ``Sampler``'s.
        image: as ``NumpyNetwork``'s.
    """

    def __init__(self, encoder: str, num_heads: int, num_actions: int, seed: int,
                 probs_fn: ProbsFn | None = None, image: Image | tuple[Image | None, ...] | None = None) -> None:
        super().__init__(seed, probs_fn)
        self.encoder, self.num_heads, self.num_actions, self.image = encoder, num_heads, num_actions, image
        self.net: NumpyNetwork | None = None

    def load(self, prepared: Mapping[str, np.ndarray]) -> None:
        """A new weights version: ``forms.prepare``'s arrays (``Weights.acting``)."""
        self.net = NumpyNetwork(prepared, self.encoder, self.num_heads, image=self.image)

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        if self.net is None:
            return np.zeros((len(obs), self.num_actions), np.float32)
        return self.net(obs)
