"""What the attention looks at: per-head token x token heatmaps of the actor's attention weights.

The weights are those of the form that acts (``attention_weights``: the workers' forward, the
graph the ONNX export writes), not a second computation of them. A token is a feature, or a
group of neighbouring features beyond ``network.max_tokens`` (``token_names`` names the group).
Row i of a head's map is where token i looks: its weights over the keys sum to 1.
``key_share`` sums the columns, the share of all attention that lands on each token. For an image
the tokens are the cells of the convolutional stem's feature map, and ``plot_image`` draws the
share of the attention each cell receives as a heat map on the frame; for a Dict or Tuple with an
image part, on that part's frame, with the share of the other parts' tokens beside it (``image_cells``
says which tokens and columns are the image's). ``state_shares`` and ``relative_heat`` give that share
at every state of an episode, for ``evaluate --video --attention``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

FEATURE_NAMES: dict[str, list[str]] = {
    "CartPole-v1": ["cart position", "cart velocity", "pole angle", "pole angular velocity"],
    "CartPole-v0": ["cart position", "cart velocity", "pole angle", "pole angular velocity"],
    "Acrobot-v1": ["cos θ1", "sin θ1", "cos θ2", "sin θ2", "θ1 velocity", "θ2 velocity"],
    "MountainCar-v0": ["position", "velocity"],
    "LunarLander-v3": ["x", "y", "x velocity", "y velocity", "angle", "angular velocity", "left leg contact",
                       "right leg contact"],
}
"""Observation feature names of the classic-control envs (gymnasium's documentation of each observation)."""


def feature_names(env_id: str, num_features: int, max_tokens: int = 8, image_tokens: int = 36) -> list[str]:
    """The env's feature names when known and of the right length, else ``x0, x1, ...``; for a Dict or Tuple
    observation the names of its tokens (``part_token_names``)."""
    from a2cper_dist.nn.features import parts

    if parts(num_features):
        return part_token_names(num_features, max_tokens, image_tokens)
    names = FEATURE_NAMES.get(env_id.split(":")[-1])
    if names is not None and len(names) == num_features:
        return list(names)
    return [f"x{i}" for i in range(num_features)]


def part_token_names(features: int, max_tokens: int, image_tokens: int = 36) -> list[str]:
    """A Dict or Tuple observation's token names, part by part as ``networks.PartsTokenizer`` makes them: the key
    for a one-token part, ``key[i]`` for each feature or categorical component, ``key[a..b]`` for a group, and
    ``key cell (row, col)`` for each cell of an image part's stem."""
    from a2cper_dist.nn.features import image_of, parts
    from a2cper_dist.nn.networks import num_tokens, stem_grid

    names: list[str] = []
    for part in parts(features):
        image = image_of(part.features)
        if image is not None:
            names += [f"{part.key} {cell}" for cell in cell_names(stem_grid(image, image_tokens))]
            continue
        t = num_tokens(part.features, max_tokens, image_tokens)
        own = token_names([f"{part.key}[{i}]" for i in range(part.width)], t) if t > 1 else [part.key]
        names += [n.replace("]..", "..").replace(f"..{part.key}[", "..") for n in own]
    return names


def attention_weights(network: Any, x: np.ndarray) -> np.ndarray:
    """[B, F] encoded features -> [B, H, T, T] attention weights (query x key) of the acting network's form.

    Raises:
        ValueError: the network has no attention encoder (``network.encoder: mlp``).
    """
    from a2cper_dist.nn.policy import ActingPolicy

    return ActingPolicy(network, seed=0).attention(np.asarray(x))  # float32 features, or an image's uint8 rows


def token_names(names: Sequence[str], num_tokens: int) -> list[str]:
    """The names of ``num_tokens`` tokens over the features ``names``: the features themselves, or for
    groups of neighbouring features ``first..last`` of each group (as ``networks.GroupTokenizer`` groups)."""
    f = len(names)
    if num_tokens == f:
        return list(names)
    size = -(-f // num_tokens)
    groups = [names[i:i + size] for i in range(0, f, size)]
    return [g[0] if len(g) == 1 else f"{g[0]}..{g[-1]}" for g in groups]


def mean_attention(weights: np.ndarray) -> np.ndarray:
    """[N, H, F, F] weights of N states -> [H, F, F], their mean."""
    if weights.ndim != 4 or weights.shape[0] == 0:
        raise ValueError(f"expected attention weights [N, H, F, F] of at least one state, got shape {weights.shape}")
    return weights.mean(axis=0)


def key_share(mean: np.ndarray) -> np.ndarray:
    """[H, F, F] mean weights -> [F]: the share of all attention (every head, every query) on each key feature."""
    totals = mean.sum(axis=(0, 1))
    return totals / totals.sum()


def state_shares(weights: np.ndarray) -> np.ndarray:
    """[N, H, T, T] weights of N states -> [N, T]: at each state, ``key_share`` of its own weights (every head,
    every query; each row sums to 1)."""
    totals = weights.sum(axis=(1, 2))
    return totals / totals.sum(axis=1, keepdims=True)


def relative_heat(shares: np.ndarray) -> np.ndarray:
    """[N, T] shares -> [N, T] heat in [0, 1]: how far above an equal share (1 / T) each token's share is, over the
    highest such excess of all N states; 0 where a token gets an equal share or less.

    One scale for the whole episode, so that a frame's colours compare with another's; the tokens that the
    attention passes over keep their pixels as they are.
    """
    excess = np.clip(np.asarray(shares, np.float64) - 1.0 / shares.shape[1], 0.0, None)
    top = float(excess.max()) if excess.size else 0.0
    return excess / top if top > 0 else excess


def plot(mean: np.ndarray, names: Sequence[str], path: str | Path, title: str) -> Path:
    """Writes one heatmap per head (query features down, key features across), labelled with ``names``.

    Args:
        mean: [H, F, F] attention weights (a mean over states, or one state's).
        names: the T token names, or the F feature names (named by groups when the tokens are groups).
        path: the PNG to write.
        title: the figure's title (env, checkpoint, how many states).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads, f, _ = mean.shape
    names = token_names(names, f)
    cols = min(heads, 4)
    rows = math.ceil(heads / cols)
    size = max(2.6, 0.45 * f + 1.4)
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols + 1.0, size * rows + 0.8), dpi=100, squeeze=False,
                             layout="constrained")
    image = None
    for h in range(rows * cols):
        ax = axes[h // cols][h % cols]
        if h >= heads:
            ax.axis("off")
            continue
        image = ax.imshow(mean[h], vmin=0.0, vmax=1.0, cmap="viridis")
        ax.set_title(f"head {h}")
        ax.set_xticks(range(f), names, rotation=60, ha="right", fontsize=8)
        ax.set_yticks(range(f), names if h % cols == 0 else [""] * f, fontsize=8)
        if f <= 8:
            for i in range(f):
                for j in range(f):
                    ax.text(j, i, f"{mean[h, i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="white" if mean[h, i, j] < 0.6 else "black")
        ax.set_xlabel("key (attended to)")
        if h % cols == 0:
            ax.set_ylabel("query")
    fig.suptitle(title)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


# -- over an image: the attention on each cell of the frame ------------------------------------------------------


class Cells(NamedTuple):
    """Where an image's stem cells are among the attention's tokens, and its frame in the encoded row: the whole
    row for an image observation, one part's columns for a Dict or Tuple with an image part."""

    grid: tuple[int, int, int]
    """(rows, columns, patch) of the stem's cells (``networks.stem_grid``)."""
    image: Any
    """The image's ``features.Image``."""
    tokens: slice
    """Its cells' tokens: cell (i, j) is token ``tokens.start + i * columns + j``."""
    columns: slice
    """Its columns of the encoded row."""
    key: str | None
    """The part's key in the observation, or None for an image observation."""

    def frame(self, row: np.ndarray) -> np.ndarray:
        """One encoded observation -> [H, W, 3] floats in [0, 1]: its image to draw (``frame_rgb``)."""
        return frame_rgb(np.asarray(row)[self.columns], self.image)

    def others(self, num_tokens: int) -> list[int]:
        """The tokens of the ``num_tokens`` that are not this image's cells (a Dict's other parts'), in order."""
        return [i for i in range(num_tokens) if not self.tokens.start <= i < self.tokens.stop]

    def heat(self, share: np.ndarray) -> np.ndarray:
        """[T] a value per token (all the attention's tokens) -> [H, W] over the frame (``cell_heat``)."""
        return cell_heat(np.asarray(share)[self.tokens], self.grid, self.image.height, self.image.width)


def image_cells(features: int, max_tokens: int, image_tokens: int) -> Cells | None:
    """The image cells of observations encoded to ``features`` (``networks.make_tokenizer``'s tokens at these
    ``network`` settings): the image observation's, or the first image part's of a Dict or Tuple; else None."""
    from a2cper_dist.nn.features import image_of, parts
    from a2cper_dist.nn.networks import num_tokens, stem_grid

    image = image_of(features)
    if image is not None:
        grid = stem_grid(image, image_tokens)
        return Cells(grid, image, slice(0, grid[0] * grid[1]), slice(0, image.height * image.width * image.channels),
                     None)
    start = 0
    for part in parts(features):
        image = image_of(part.features)
        if image is not None:
            grid = stem_grid(image, image_tokens)
            return Cells(grid, image, slice(start, start + grid[0] * grid[1]),
                         slice(part.offset, part.offset + part.width), part.key)
        start += num_tokens(part.features, max_tokens, image_tokens)
    return None


def outside(share: np.ndarray, cells: Cells, names: Sequence[str], most: int = 3) -> str:
    """The share of the attention on the tokens outside the image, in words: each one named when there are at most
    ``most`` (``direction 23%``), else their total; "" for an image observation, whose tokens are all cells."""
    rest = cells.others(len(share))
    if not rest:
        return ""
    if len(rest) <= most:
        return ", ".join(f"{names[i]} {share[i]:.0%}" for i in rest)
    return f"{len(rest)} tokens outside {cells.key} {float(np.sum(np.asarray(share)[rest])):.0%}"


def cell_names(grid: tuple[int, int, int]) -> list[str]:
    """``cell (row, col)`` for each token of an image encoder, in token order."""
    rows, cols, _ = grid
    return [f"cell ({i // cols}, {i % cols})" for i in range(rows * cols)]


def frame_rgb(row: np.ndarray, image: Any) -> np.ndarray:
    """One encoded observation of an image (``Features.image``) -> [H, W, 3] floats in [0, 1] to draw: its colours
    when it has 3 channels, else the largest of its channels as grey (MinAtar's and MiniGrid's object channels)."""
    h, w, c = image.height, image.width, image.channels
    x = np.asarray(row, np.float32).reshape((h, w, c) if image.layout == "hwc" else (c, h, w))
    x = (x if image.layout == "hwc" else np.moveaxis(x, 0, -1)) * image.scale
    rgb = x if c == 3 else np.repeat(x.max(axis=-1, keepdims=True), 3, axis=-1)
    return np.clip(rgb, 0.0, 1.0)


def cell_heat(share: np.ndarray, grid: tuple[int, int, int], height: int, width: int) -> np.ndarray:
    """[T] attention on each cell -> [height, width]: each pixel the share of the cell it lies in (the stem pads the
    frame at its bottom and right to whole cells; the padding is cut off)."""
    rows, cols, patch = grid
    return np.kron(np.asarray(share, np.float64).reshape(rows, cols), np.ones((patch, patch)))[:height, :width]


def plot_image(mean: np.ndarray, cells: Cells, row: np.ndarray, path: str | Path, title: str,
               names: Sequence[str] = ()) -> Path:
    """A heat map on the frame per head, and one of every head: the share of the attention each cell receives
    (``mean`` [H, T, T] averaged over its queries), over ``row``'s image (one encoded observation). For a Dict's
    image part, each panel's title also gives the share on the other tokens (``outside``, named by ``names``).

    Returns the PNG written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = mean.shape[0]
    shares = [*mean.mean(axis=1), key_share(mean)]  # per head (each sums to 1 over the tokens), then all heads
    labels = [f"head {h}" for h in range(heads)] + ["all heads"]
    names = list(names) or [f"token {i}" for i in range(mean.shape[-1])]
    rgb = cells.frame(row)
    cols = min(len(shares), 4)
    rows = math.ceil(len(shares) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows + 0.6), dpi=100, squeeze=False,
                             layout="constrained")
    shown = None
    top = max(float(np.max(s[cells.tokens])) for s in shares)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        ax.axis("off")
        if k >= len(shares):
            continue
        ax.imshow(rgb, interpolation="nearest")
        shown = ax.imshow(cells.heat(shares[k]), cmap="inferno", alpha=0.6, vmin=0.0, vmax=top,
                          interpolation="nearest")
        rest = outside(shares[k], cells, names)
        ax.set_title(f"{labels[k]}\n{rest}" if rest else labels[k], fontsize=9 if rest else None)
    fig.suptitle(title)
    if shown is not None:
        fig.colorbar(shown, ax=axes.ravel().tolist(), shrink=0.8, label="share of the attention on the cell")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
