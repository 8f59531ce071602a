"""The acting network's forward in numpy: what an env worker runs once per step.

A step's forward is a few small arrays (E envs x F features); torch spends several
microseconds of dispatch on each of its ~20 ops, numpy about one. The maths is ``forms``'s,
the same code the learner and the ONNX export run, in the numpy namespace, from the constants
``forms.prepare`` computes once per weights version (``tests/unit/test_attention_forms.py``
checks it against the modules). No Ray; torch only where ``forms`` prepares the constants.
"""

from __future__ import annotations

from collections.abc import Mapping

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
        image: the observation's ``Features.image`` (its rows are then uint8), or None.
    """

    def __init__(self, prepared: Mapping[str, np.ndarray], encoder: str, num_heads: int = 1,
                 form: str | None = None, image: Image | None = None) -> None:
        self.p = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in prepared.items()}
        self.encoder, self.num_heads, self.form, self.image = encoder, num_heads, form, image

    def _rows(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x) if self.image is not None else np.asarray(x, np.float32)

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
