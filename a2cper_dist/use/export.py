"""``python -m a2cper_dist.export RUN_DIR OUT.onnx``: the acting network alone, as an ONNX file.

The graph is the one that acts: the workers' form of the network (``nn/forms.py``, the
bilinear or the textbook attention from the same constants), traced from torch; any other
network is traced as its module. The file runs without this package (``onnxruntime`` is
enough). Its input ``obs`` is [B, F] float32, the encoded observation (a Box observation
flattened; a Discrete or MultiDiscrete one its rows of the embedding table; an image its uint8
values, which the graph scales; a Dict or Tuple one its parts side by side, which the metadata's
``observation_parts`` lists, as uint8 when they are images and small categorical parts: see
``runtime/envs.ObsEncoder`` and ``nn.features.obs_dtype``); its output [B, A] is the actor's
logits (``logits``) or, for DQN, the Q-values (``q_values``). The greedy action is
``argmax + action_start``. The file's metadata (``onnx.load(path).metadata_props``) records
env_id, algo, action_start, the feature count and the checkpoint it came from. Needs the
``export`` extra (``pip install -e ".[export]"``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from a2cper_dist.config import ConfigError
from a2cper_dist.nn.features import cardinalities, obs_dtype, parts
from a2cper_dist.nn.policy import ActingForm, has_fast_form
from a2cper_dist.persist.errors import CheckpointError
from a2cper_dist.runtime.envs import EnvError
from a2cper_dist.use import trained

INSTALL_HINT = 'ONNX export needs the export extra: pip install -e ".[export]"'
EXAMPLE_BATCH = 4
"""Batch of the example input traced at export (more than 1, so the batch axis stays dynamic)."""


class ExportError(ValueError):
    """An export that cannot be done: the message says why."""


def output_name(algo: str) -> str:
    return "q_values" if algo == "dqn" else "logits"


def export_onnx(loaded: trained.Loaded, path: str | Path) -> Path:
    """Writes ``loaded``'s acting network to ``path`` as ONNX, with a dynamic batch axis and metadata.

    Raises:
        ExportError: the export extra is not installed, or the file name does not end in .onnx.
    """
    try:
        import onnx
        import onnxscript  # noqa: F401  (torch's exporter needs it)
    except ImportError:
        raise ExportError(INSTALL_HINT) from None
    out = Path(path)
    if out.suffix.lower() != ".onnx":
        raise ExportError(f"{out}: the file name must end in .onnx")
    out.parent.mkdir(parents=True, exist_ok=True)
    info, network = loaded.info, loaded.network.eval()
    if has_fast_form(network):
        network = ActingForm(network, info.encoder.dim).eval()
    uint8 = obs_dtype(info.encoder.dim) == np.uint8  # an image's rows (and a Dict's that fit) are uint8
    example = torch.zeros(EXAMPLE_BATCH, info.encoder.dim, dtype=torch.uint8 if uint8 else torch.float32)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(network, (example,), str(out), input_names=["obs"],
                          output_names=[output_name(loaded.cfg.run.algo)],
                          dynamic_shapes={"obs": {0: torch.export.Dim("batch")}}, dynamo=True, verbose=False)
    model = onnx.load(str(out))
    layout = [{"key": p.key, "offset": p.offset, "width": p.width, "cardinalities": list(cardinalities(p.features))}
              for p in parts(info.encoder.dim)]
    onnx.helper.set_model_props(model, {
        **({"observation_parts": json.dumps(layout)} if layout else {}),
        "env_id": info.env_id, "algo": loaded.cfg.run.algo, "action_start": str(info.action_start),
        "num_features": str(info.encoder.dim), "num_actions": str(info.num_actions),
        "observation_encoding": info.encoder.kind, "checkpoint": str(loaded.source),
        "greedy_action": f"argmax({output_name(loaded.cfg.run.algo)}) + action_start",
    })
    onnx.save(model, str(out))
    return out


def onnx_actions(path: str | Path, features: np.ndarray) -> np.ndarray:
    """Greedy action indices [B] (0-based) that the exported file gives for encoded features [B, F], by onnxruntime."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    dtype = np.uint8 if session.get_inputs()[0].type == "tensor(uint8)" else np.float32
    (outputs,) = session.run(None, {"obs": np.ascontiguousarray(features, dtype=dtype)})
    return np.asarray(outputs).argmax(axis=-1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m a2cper_dist.export", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", metavar="RUN_DIR", help="a run directory, or one of its checkpoints")
    p.add_argument("out", metavar="OUT.onnx", help="the file to write")
    p.add_argument("--checkpoint", default="latest", choices=trained.CHECKPOINTS,
                   help="for a run directory: the latest or the best checkpoint (default: latest)")
    p.add_argument("--env", default=None, metavar="ENV_ID",
                   help="the env as you name it (module:EnvId imports module): needed, or --trust-env-module, when "
                        "the run's env id names a module (default: the run's env id)")
    p.add_argument("--trust-env-module", action="store_true",
                   help="import the module that the run directory's env id (module:EnvId) names")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        loaded = trained.load(args.source, args.checkpoint, env_id=args.env, trust_env_module=args.trust_env_module)
        path = export_onnx(loaded, args.out)
    except (CheckpointError, ConfigError, EnvError, ExportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    dtype = np.dtype(obs_dtype(loaded.info.encoder.dim)).name
    print(f"wrote {path} from {trained.describe(loaded)}; input obs [B, {loaded.info.encoder.dim}] {dtype}, "
          f"output {output_name(loaded.cfg.run.algo)} [B, {loaded.info.num_actions}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
