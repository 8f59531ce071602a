"""What the attention looks at: per-head token x token heatmaps of the actor's attention weights.

The weights are those of the form that acts (``attention_weights``: the workers' forward, the
graph the ONNX export writes), not a second computation of them. A token is a feature, or a
group of neighbouring features beyond ``network.max_tokens`` (``token_names`` names the group).
Row i of a head's map is where token i looks: its weights over the keys sum to 1.
``key_share`` sums the columns, the share of all attention that lands on each token. For an image
the tokens are the cells of the convolutional stem's feature map, and ``plot_image`` draws the
share of the attention each cell receives as a heat map on the frame. ``state_shares`` and
``relative_heat`` give that share at every state of an episode, for ``evaluate --video --attention``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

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


def image_grid(network: Any) -> tuple[int, int, int] | None:
    """(rows, columns, patch) of an image encoder's cells (``networks.ConvTokenizer``: token ``i * columns + j`` is
    cell (i, j), the frame's ``patch x patch`` pixels from (i * patch, j * patch)), or None for other encoders."""
    tokens = getattr(getattr(network, "encoder", None), "tokens", None)
    grid, patch = getattr(tokens, "grid", None), getattr(tokens, "patch", None)
    if grid is None or patch is None:
        return None
    return int(grid[0]), int(grid[1]), int(patch)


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


def plot_image(mean: np.ndarray, grid: tuple[int, int, int], image: Any, frame: np.ndarray, path: str | Path,
               title: str) -> Path:
    """A heat map on the frame per head, and one of every head: the share of the attention each cell receives
    (``mean`` [H, T, T] averaged over its queries), over ``frame`` (one encoded observation).

    Returns the PNG written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = mean.shape[0]
    shares = [*mean.mean(axis=1), key_share(mean)]  # per head (each sums to 1 over the cells), then all heads
    labels = [f"head {h}" for h in range(heads)] + ["all heads"]
    rgb = frame_rgb(frame, image)
    cols = min(len(shares), 4)
    rows = math.ceil(len(shares) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows + 0.6), dpi=100, squeeze=False,
                             layout="constrained")
    shown = None
    top = max(float(np.max(s)) for s in shares)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        ax.axis("off")
        if k >= len(shares):
            continue
        ax.imshow(rgb, interpolation="nearest")
        shown = ax.imshow(cell_heat(shares[k], grid, image.height, image.width), cmap="inferno", alpha=0.6,
                          vmin=0.0, vmax=top, interpolation="nearest")
        ax.set_title(labels[k])
    fig.suptitle(title)
    if shown is not None:
        fig.colorbar(shown, ax=axes.ravel().tolist(), shrink=0.8, label="share of the attention on the cell")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
