"""``python -m a2cper_dist.evaluate RUN_DIR``: run a trained agent, and watch it or see its attention.

Loads the acting network from one of the run's checkpoints (``weights_only``), runs
``--episodes`` episodes side by side (episode i reset with seed ``--seed + i``), prints the
mean ± std of the returns and writes ``RUN_DIR/eval-<checkpoint>-<time>.json``. ``--video``
records episodes from the env's ``rgb_array`` rendering; ``--attention`` draws the actor's
attention weights, averaged over every state the episodes visit (or for ``--attention-state``).
``--video`` with ``--attention`` also draws each state's attention on its frame: a heat map over an
image's cells (a Dict's image part's, with a bar per other token under the frame), or a bar per token
under the frame for other observations.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from a2cper_dist.config import ConfigError
from a2cper_dist.persist.errors import CheckpointError
from a2cper_dist.persist.rundir import versions
from a2cper_dist.persist.serialization import write_atomic
from a2cper_dist.runtime.envs import EnvError, make_env_fn
from a2cper_dist.use import attention_map, trained, video
from a2cper_dist.use.episodes import EvalResult, capped_line, episode_cap, run_episodes

MAX_ATTENTION_STATES = 20_000
"""States kept for the attention map (the first ones visited): enough for a stable mean, bounded memory."""
VIDEO_SOURCES = ("auto", "render", "observation")
ATTENTION_CHUNK = 1024
"""States per call of the attention over a video's frames (bounded memory for a long episode)."""
DRAWN = {"overlay": "a heat map", "bars": "bars", "overlay and bars": "a heat map and bars"}
"""How the video's attention is drawn (``attention_frames``), in words."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m a2cper_dist.evaluate", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (what launch wrote)")
    p.add_argument("--checkpoint", default="latest", metavar="latest|best|PATH",
                   help="latest: the newest rolling checkpoint; best: the acting network at the run's highest greedy "
                        "evaluation; or the path of a checkpoint (a ckpt-* directory or an acting.pt) of this run's "
                        "env and algorithm (default: latest)")
    p.add_argument("--env", default=None, metavar="ENV_ID",
                   help="the env as you name it (module:EnvId imports module): needed, or --trust-env-module, when "
                        "the run's env id names a module (default: the run's env id)")
    p.add_argument("--trust-env-module", action="store_true",
                   help="import the module that the run directory's env id (module:EnvId) names; a run directory "
                        "is data, and without this nothing it names is imported")
    p.add_argument("--episodes", type=int, default=10, metavar="N", help="episodes, run side by side (default: 10)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="episode i is reset with seed SEED + i (default: 0)")
    p.add_argument("--stochastic", action="store_true",
                   help="sample actions from the policy instead of taking the greedy one (DQN: epsilon-greedy)")
    p.add_argument("--video", metavar="PATH", help="record episodes to PATH (.gif or .mp4; needs the video extra)")
    p.add_argument("--video-episodes", type=int, default=1, metavar="N",
                   help="episodes recorded, one after another (default: 1)")
    p.add_argument("--fps", type=float, default=None,
                   help="video frames per second (default: the env's render_fps, or 30)")
    p.add_argument("--video-from", choices=VIDEO_SOURCES, default="auto",
                   help="what the video shows: the env's rgb_array rendering, or an image observation (or a Dict's "
                        "image part) itself: what the agent sees, MiniGrid's view, where the rendering shows the whole "
                        "grid; auto: the rendering, else the observation of an image policy (default: auto)")
    p.add_argument("--attention", metavar="PNG",
                   help="draw the actor's attention (one feature x feature heatmap per head; for an image or a "
                        "Dict's image part, the attention on each cell as a heat map on the first visited frame) "
                        "averaged over the visited states to PNG; with --video, also each state's attention on every "
                        "frame: for an image, the cells above an equal share of it as a heat map (a Dict's other "
                        "tokens as bars under it); else one bar per feature under the frame")
    p.add_argument("--attention-state", metavar="X1,X2,...",
                   help="with --attention: draw it for this one observation instead (comma-separated values)")
    return p


def _check_args(args: argparse.Namespace) -> None:
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    if args.video_episodes < 1 or args.video_episodes > args.episodes:
        raise ConfigError(f"--video-episodes must be in [1, --episodes={args.episodes}], got {args.video_episodes}")
    if args.fps is not None and not args.fps > 0:
        raise ConfigError(f"--fps must be > 0, got {args.fps}")
    if args.attention_state and not args.attention:
        raise ConfigError("--attention-state needs --attention PNG (where to draw it)")
    if args.attention and Path(args.attention).suffix.lower() != ".png":
        raise ConfigError(f"--attention {args.attention}: the file name must end in .png")
    if args.video_from != "auto" and not args.video:
        raise ConfigError("--video-from needs --video PATH")


def load_for(args: argparse.Namespace) -> trained.Loaded:
    """The checkpoint that ``--checkpoint`` names, refused when it is of another env or algorithm than RUN_DIR."""
    run_dir = Path(args.run_dir)
    run_cfg = trained.run_config(run_dir)
    named = args.checkpoint in trained.CHECKPOINTS
    return trained.load(run_dir if named else args.checkpoint, args.checkpoint if named else "latest", expect=run_cfg,
                        env_id=args.env, trust_env_module=args.trust_env_module)


def parse_state(text: str, policy: trained.TrainedPolicy) -> np.ndarray:
    """``"0.1,0,-0.2,0"`` -> one observation of the env's observation space."""
    try:
        values = np.array([float(v) for v in text.split(",")], dtype=np.float64)
    except ValueError:
        raise ConfigError(f"--attention-state {text!r}: expected comma-separated numbers") from None
    space = policy.observation_space
    if policy.info.encoder.leaves:
        raise ConfigError(f"--attention-state takes the numbers of one Box or Discrete observation; {policy.env_id} "
                          f"observations are a {type(space).__name__}: use --attention over episodes")
    shape = tuple(getattr(space, "shape", ()) or ())
    if values.size == 1 and shape == ():
        return values.reshape(()).astype(np.int64)
    if values.size != int(np.prod(shape)):
        raise ConfigError(f"--attention-state has {values.size} values; {policy.env_id} observations have shape "
                          f"{shape}")
    return values.reshape(shape).astype(np.float32)


def video_source(args: argparse.Namespace, info: Any, cells: attention_map.Cells | None) -> str:
    """``render`` or ``observation``: what ``--video`` records (``--video-from``), refused in one line when the env
    has no ``rgb_array`` rendering or the observation has no image (``cells``)."""
    if args.video_from == "observation" and cells is None:
        raise video.VideoError(f"--video-from observation needs an image observation or a Dict with an image part; "
                               f"{info.env_id}'s is neither")
    if args.video_from == "observation":
        return "observation"
    probe = make_env_fn(info.env_id, info.env_cfg)()
    try:
        if args.video_from == "auto" and cells is not None and not video.renders(probe):
            return "observation"
        video.check_renders(probe, info.env_id)
    finally:
        probe.close()
    return "render"


class Recorder:
    """Keeps the frames of the first ``episodes`` episodes (envs wrapped in ``video.LastObservation``): the env's
    rendering, or an image observation itself (``cells``: where its image is in the row); with ``keep_rows``, also
    the encoded observation each frame shows, for its attention."""

    def __init__(self, envs: list, episodes: int, info: Any, cells: attention_map.Cells | None = None,
                 keep_rows: bool = False) -> None:
        self.envs, self.info, self.cells = envs, info, cells
        self.keep_rows = keep_rows
        self.frames: list[list[np.ndarray]] = [[] for _ in range(episodes)]
        self.rows: list[list[np.ndarray]] = [[] for _ in range(episodes)]

    def __call__(self, i: int) -> None:
        if i >= len(self.frames):
            return
        if self.cells is None and not self.keep_rows:  # a plain rendered video needs no encoded observation
            self.frames[i].append(video.check_frame(self.envs[i].render(), self.info.env_id))
            return
        row: np.ndarray = self.info.encoder.encode_list([self.envs[i].obs])[0]
        if self.cells is not None:
            rgb = self.cells.frame(row)
            self.frames[i].append(np.rint(rgb * 255.0).astype(np.uint8))
        else:
            self.frames[i].append(video.check_frame(self.envs[i].render(), self.info.env_id))
        if self.keep_rows:
            self.rows[i].append(row)

    def all_frames(self) -> list[np.ndarray]:
        return [f for episode in self.frames for f in episode]

    def all_rows(self) -> np.ndarray:
        """[N, F] the encoded observation of each frame, in the frames' order."""
        return np.stack([r for episode in self.rows for r in episode])


def attention_frames(network: Any, frames: list[np.ndarray], rows: np.ndarray, cells: attention_map.Cells | None,
                     names: list[str]) -> tuple[list[np.ndarray], str]:
    """Each frame with its own state's attention (all heads): on an image policy's frames the heat of
    ``attention_map.relative_heat`` over its cells (``video.overlay``), else a bar per token of its share (the
    episode's highest share fills the strip; a grey line marks an equal share), coloured by the same heat
    (``video.bar_strip``). A Dict's image part gets the heat map and its other tokens the bars, on one scale.
    Returns the frames and what it drew (``overlay``, ``bars`` or ``overlay and bars``)."""
    shares = np.concatenate([attention_map.state_shares(trained.attention_weights(network, rows[k:k + ATTENTION_CHUNK]))
                             for k in range(0, len(rows), ATTENTION_CHUNK)])  # [N, T]
    heat = attention_map.relative_heat(shares)
    top = float(shares.max())
    level = 1.0 / shares.shape[1] / top
    if cells is None:
        labels = video.label_row(names, frames[0].shape[1])
        return [video.bar_strip(f, s / top, h, labels, level=level) for f, s, h in zip(frames, shares, heat)], "bars"
    drawn = [video.overlay(f, cells.heat(h)) for f, h in zip(frames, heat)]
    rest = cells.others(shares.shape[1])
    if not rest:
        return drawn, "overlay"
    labels = video.label_row([names[i] for i in rest], frames[0].shape[1])
    return [video.bar_strip(f, s[rest] / top, h[rest], labels, level=level)
            for f, s, h in zip(drawn, shares, heat)], "overlay and bars"


def evaluate(args: argparse.Namespace, echo=print) -> dict[str, Any]:
    """Runs the evaluation that ``args`` describes; returns what it writes to the eval JSON."""
    _check_args(args)
    loaded = load_for(args)
    policy = trained.TrainedPolicy(loaded, seed=args.seed)
    info = loaded.info
    state = parse_state(args.attention_state, policy) if args.attention_state else None
    if args.attention:  # an mlp encoder has none: say so before running any episode
        trained.attention_weights(policy.network, np.zeros((1, info.encoder.dim), np.float32))
    recorded = args.video_episodes if args.video else 0
    net_cfg = loaded.cfg.network
    cells = attention_map.image_cells(info.encoder.dim, net_cfg.max_tokens, net_cfg.image_tokens)
    source = "render"
    if args.video:
        video.check_target(args.video)
        source = video_source(args, info, cells)
    kwargs = {"render_mode": "rgb_array"} if source == "render" else {}
    envs = [video.LastObservation(make_env_fn(info.env_id, info.env_cfg, **kwargs)()) if i < recorded
            else make_env_fn(info.env_id, info.env_cfg)()
            for i in range(args.episodes)]
    try:
        recorder = Recorder(envs, recorded, info, cells if source == "observation" else None,
                            keep_rows=bool(args.attention)) if recorded else None
        visited: list[np.ndarray] = []
        kept = [0]

        def observe(idx: np.ndarray, x: np.ndarray) -> None:
            if kept[0] < MAX_ATTENTION_STATES:
                visited.append(x[: MAX_ATTENTION_STATES - kept[0]])
                kept[0] += len(visited[-1])

        seeds = [args.seed + i for i in range(args.episodes)]
        cap = episode_cap(info, loaded.cfg.eval.max_episode_steps)
        result: EvalResult = run_episodes(info, envs, seeds,
                                          lambda x: policy.act_features(x, deterministic=not args.stochastic),
                                          observe=observe if args.attention and state is None else None,
                                          after_step=recorder, max_steps=cap)
        fps = args.fps or float((envs[0].metadata or {}).get("render_fps") or 30)
    finally:
        for env in envs:
            env.close()
    name = trained.checkpoint_name(loaded.source)
    echo(f"checkpoint: {trained.describe(loaded)}")
    mode = "stochastic" if args.stochastic else "greedy"
    echo(f"{args.episodes} {mode} episodes (seeds {seeds[0]}..{seeds[-1]}): return {result.mean:.2f} ± "
         f"{result.std:.2f}, length {np.mean(result.lengths):.1f}")
    if result.capped:
        echo(capped_line(result, cap))
    doc: dict[str, Any] = {
        "env_id": info.env_id, "algo": loaded.cfg.run.algo, "checkpoint": str(loaded.source), "checkpoint_name": name,
        "checkpoint_meta": trained.meta_json(loaded), "episodes": args.episodes, "seed": args.seed,
        "seeds": seeds, "deterministic": not args.stochastic, "return_mean": result.mean, "return_std": result.std,
        "returns": result.returns, "lengths": result.lengths, "length_mean": float(np.mean(result.lengths)),
        "max_episode_steps": cap, "capped_episodes": result.capped,
    }
    if cells is not None and cells.key is None:  # an image observation: its tokens are its cells
        names = attention_map.cell_names(cells.grid)
    else:
        names = attention_map.feature_names(info.env_id, info.encoder.dim, net_cfg.max_tokens, net_cfg.image_tokens)
    if recorder is not None:
        frames = [video.enlarge(f) for f in recorder.all_frames()]
        drawn = None
        if args.attention:
            frames, drawn = attention_frames(policy.network, frames, recorder.all_rows(), cells, names)
        path = video.write(args.video, frames, fps)
        doc["video"] = {"path": str(path), "frames": len(frames), "fps": fps, "episodes": recorded,
                        "source": source, "attention": drawn}
        what = f", the attention as {DRAWN[drawn]}" if drawn else ""
        echo(f"video: {path} ({len(frames)} frames, {recorded} episode(s), from the {source}{what})")
    if args.attention:
        if state is not None:
            mean = policy.attention(state)
            title, states = f"{info.env_id}: attention at one state", 1
        else:
            mean = attention_map.mean_attention(np.concatenate(
                [trained.attention_weights(policy.network, x) for x in visited]))
            states = kept[0]
            title = f"{info.env_id}: attention, mean over {states:,} states of {args.episodes} episodes"
        if cells is not None:  # a heat map on the frame: its first visited state
            frame = policy.features(state)[0][0] if state is not None else visited[0][0]  # an encoded row
            path = attention_map.plot_image(mean, cells, frame, args.attention, f"{title}\n{name}", names)
        else:
            path = attention_map.plot(mean, names, args.attention, f"{title}\n{name}")
        share = attention_map.key_share(mean)
        doc["attention"] = {"path": str(path), "states": states, "features": names,
                            "key_share": [round(float(s), 4) for s in share],
                            "mean": np.round(mean, 4).tolist()}
        top = ", ".join(f"{names[i]} {share[i]:.0%}" for i in np.argsort(-share)[:3])
        echo(f"attention: {path} (most attended: {top})")
    doc.update({"args": vars(args), "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "versions": versions()})
    out = _eval_path(Path(args.run_dir), name)
    write_atomic(out, (json.dumps(doc, indent=2) + "\n").encode())
    doc["written_to"] = str(out)
    echo(f"wrote {out}")
    return doc


def _eval_path(run_dir: Path, name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path, n = run_dir / f"eval-{name}-{stamp}.json", 1
    while path.exists():
        path, n = run_dir / f"eval-{name}-{stamp}-{n}.json", n + 1
    return path


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        evaluate(args)
    except (CheckpointError, ConfigError, EnvError, video.VideoError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
