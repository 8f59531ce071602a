"""The acting network's forward in numpy: what an env worker runs once per step.

A step's forward is a few small arrays (E envs x F features); torch spends several
microseconds of dispatch on each of its ~20 ops, numpy about one. The maths is
``stacked``'s, from the constants ``stacked.prepare`` computes once per weights version
(``tests/unit/test_policy_fast.py`` checks it against the torch forward). No Ray, no torch.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class NumpyNetwork:
    """``networks.DiscreteHead`` (attention or mlp encoder) as numpy, for one network.

    Args:
        prepared: ``stacked.prepare``'s output as float32 numpy arrays, leading N = 1 removed.
        encoder: ``attention`` or ``mlp``.
    """

    def __init__(self, prepared: Mapping[str, np.ndarray], encoder: str) -> None:
        p = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in prepared.items()}
        self.encoder = encoder
        self.out_w, self.out_b = p["out.weight"].T.copy(), p["out.bias"]
        if encoder == "attention":
            self.coef, self.u = p["encoder.coef"], p["encoder.u"]  # [(F+1)^2, F*F*H], [2*F*H, D]
            self.w_tok, self.b_tok = p["encoder.w_tok"][0], p["encoder.b_tok"][0]  # [F, D] each
            self.ln_w, self.ln_b = p["encoder.norm.weight"], p["encoder.norm.bias"]
            self.head_w, self.head_b = p["encoder.head.0.weight"].T.copy(), p["encoder.head.0.bias"]
        else:
            self.w1, self.b1 = p["encoder.net.0.weight"].T.copy(), p["encoder.net.0.bias"]
            self.w2, self.b2 = p["encoder.net.2.weight"].T.copy(), p["encoder.net.2.bias"]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """[E, F] float32 -> outputs [E, A] float32."""
        x = np.asarray(x, np.float32)
        if self.encoder == "attention":
            hidden = self._attention(x)
        else:
            hidden = np.maximum(np.maximum(x @ self.w1 + self.b1, 0.0) @ self.w2 + self.b2, 0.0)
        return hidden @ self.out_w + self.out_b

    def _attention(self, x: np.ndarray) -> np.ndarray:
        b, f = x.shape
        d = self.u.shape[1]
        phi = np.ones((b, f + 1), np.float32)
        phi[:, :f] = x
        scores = ((phi[:, :, None] * phi[:, None, :]).reshape(b, -1) @ self.coef).reshape(b, f, f, -1)
        scores = np.exp(scores - scores.max(axis=1, keepdims=True))  # softmax over keys (axis 1)
        probs = scores / scores.sum(axis=1, keepdims=True)  # [E, F_key, F_query, H]
        mixed = np.stack([probs * x[:, :, None, None], probs], axis=1)  # [E, 2, F_key, F_query, H]
        mixed = mixed.transpose(0, 3, 1, 2, 4).reshape(b * f, -1)  # [E*F_query, (a, F_key, H)]
        res = mixed @ self.u + (x[:, :, None] * self.w_tok + self.b_tok).reshape(b * f, d)
        centred = res - res.mean(axis=1, keepdims=True)
        normed = centred / np.sqrt((centred * centred).mean(axis=1, keepdims=True) + 1e-5)
        pooled = normed.reshape(b, f, d).mean(axis=1) * self.ln_w + self.ln_b
        return np.maximum(pooled @ self.head_w + self.head_b, 0.0)


def softmax(logits: np.ndarray) -> np.ndarray:
    """[E, A] -> [E, A] float64 probabilities."""
    z = logits.astype(np.float64)
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)
