"""The learner's part of a checkpoint: networks, targets, optimizer, counters and RNG, exactly.

Saved with ``torch.save`` and read back only with ``torch.load(weights_only=True)`` (tensors,
numbers, strings, lists and dicts; never arbitrary objects), and never retried without it.
The checkpoint directory (``write_checkpoint`` / ``latest_checkpoint``) holds it beside the
replay snapshot and the driver's counters, with a manifest written last, in a directory that is
renamed into place once complete.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
import uuid
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import torch

from a2cper_dist.persist.serialization import _fsync_dir, write_atomic
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.telemetry.histogram import Histogram

SCHEMA_VERSION = 2
KIND = "a2cper-learner"


class CheckpointError(ValueError):
    """A checkpoint part that cannot be used; the message names it and says why."""


def learner_state(learner: Learner) -> dict[str, Any]:
    return {
        "kind": KIND, "schema": SCHEMA_VERSION, "algo": learner.algo.name,
        "networks": {name: m.state_dict() for name, m in learner.algo.networks.items()},
        "optimizer": learner.algo.optimizer.state_dict(),
        "updates": learner.updates, "weights_version": learner.weights_version,
        "busy_seconds": learner.busy_seconds, "skipped_updates": learner.skipped_updates,
        "update_seconds": learner.update_seconds.to_dict(), "torch_rng": torch.get_rng_state(),
    }


def save_learner(learner: Learner) -> bytes:
    buf = io.BytesIO()
    torch.save(learner_state(learner), buf)
    return buf.getvalue()


def load_learner(learner: Learner, data: bytes, source: str = "<bytes>") -> None:
    """Restores ``learner`` in place from ``save_learner``'s bytes."""
    try:
        state = torch.load(io.BytesIO(data), map_location=learner.device, weights_only=True)
    except Exception as exc:  # weights_only refuses pickled objects; truncated files fail to parse
        raise CheckpointError(f"{source}: not a loadable learner checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or state.get("kind") != KIND:
        raise CheckpointError(f"{source}: not a learner checkpoint")
    if state.get("schema") != SCHEMA_VERSION:
        raise CheckpointError(f"{source}: schema version {state.get('schema')!r}, this code reads {SCHEMA_VERSION}")
    if state.get("algo") != learner.algo.name:
        raise CheckpointError(f"{source}: holds a {state.get('algo')!r} learner, this run is {learner.algo.name!r}")
    try:
        networks = state["networks"]
        if set(networks) != set(learner.algo.networks):
            raise KeyError(f"networks {sorted(networks)}, expected {sorted(learner.algo.networks)}")
        for name, module in learner.algo.networks.items():
            module.load_state_dict(networks[name])
        learner.algo.optimizer.load_state_dict(state["optimizer"])
        learner.algo.updates, learner.weights_version = int(state["updates"]), int(state["weights_version"])
        learner.busy_seconds, learner.skipped_updates = float(state["busy_seconds"]), int(state["skipped_updates"])
        learner.update_seconds = Histogram.from_dict(state["update_seconds"])
        torch.set_rng_state(state["torch_rng"])
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{source}: does not fit this config's networks ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None


# ----------------------------------------------------------------------------- the checkpoint directory

MANIFEST = "manifest.json"
PARTS = ("learner.pt", "replay.msgpack", "driver.json")


class Checkpoint(NamedTuple):
    """A complete checkpoint as bytes: the learner, the replay and the driver's counters."""

    path: Path
    learner: bytes
    replay: bytes
    driver: dict[str, Any]


TMP_PREFIX = ".tmp-"
"""A checkpoint being written: ``.tmp-ckpt-<tag>-<random>``, swapped in once complete."""
ASIDE_PREFIX = ".old-"
"""The checkpoint a swap replaces, set aside for the moment of the swap: ``.old-ckpt-<tag>-<random>``."""


def write_checkpoint(root: Path, tag: int, learner: bytes, replay: bytes, driver: dict[str, Any], keep: int) -> Path:
    """Writes ``root/ckpt-<tag>``: into a new temporary directory, then renamed into place; never rewritten in place.

    Each part is written atomically, then the manifest (schema, sha256 of each part) last, all in
    ``.tmp-ckpt-<tag>-*``; only a complete one is renamed to ``ckpt-<tag>``. A checkpoint already
    under that tag (a final one at a periodic one's env steps, a stop right after ``--resume``) is
    renamed aside first and deleted only once the new one is in, so a writer killed at any moment
    leaves a complete checkpoint of the tag for ``latest_checkpoint``. What a killed writer left
    (temporary or aside directories) is cleaned up here, before writing. Only after the new one is in
    are older checkpoints beyond ``keep`` deleted.
    """
    root.mkdir(parents=True, exist_ok=True)
    _clean_up(root)
    path = root / f"ckpt-{tag:012d}"
    blobs = {"learner.pt": learner, "replay.msgpack": replay, "driver.json": json.dumps(driver).encode()}
    manifest = {"schema": SCHEMA_VERSION, "parts": {n: {"sha256": hashlib.sha256(d).hexdigest(), "bytes": len(d)}
                                                    for n, d in blobs.items()}}
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f"{TMP_PREFIX}{path.name}-"))
    try:  # an incomplete checkpoint leaves nothing behind (a full disk gets space back)
        for name, data in blobs.items():
            write_atomic(tmp / name, data)
        write_atomic(tmp / MANIFEST, json.dumps(manifest, indent=2).encode())
        _swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    complete = [p for p in sorted(root.glob("ckpt-*")) if (p / MANIFEST).exists()]
    for old in complete[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return path


def _swap_in(new: Path, path: Path) -> None:
    """Renames the complete directory ``new`` to ``path``; one already there is set aside, then deleted."""
    if not path.exists():
        os.rename(new, path)
        _fsync_dir(path.parent)
        return
    aside = path.parent / f"{ASIDE_PREFIX}{path.name}-{uuid.uuid4().hex[:8]}"
    os.rename(path, aside)  # from here until the next rename, latest_checkpoint reads the tag from ``aside``
    try:
        os.rename(new, path)
    except BaseException:
        os.rename(aside, path)
        raise
    _fsync_dir(path.parent)
    shutil.rmtree(aside, ignore_errors=True)


def _tag_name(aside: Path) -> str:
    """``ckpt-<tag>`` of an aside directory ``.old-ckpt-<tag>-<random>``."""
    return aside.name[len(ASIDE_PREFIX):].rsplit("-", 1)[0]


def _clean_up(root: Path) -> None:
    """Deletes what a killed writer left; an aside checkpoint whose tag has no complete one goes back in place."""
    for tmp in root.glob(f"{TMP_PREFIX}ckpt-*"):
        shutil.rmtree(tmp, ignore_errors=True)
    for aside in sorted(root.glob(f"{ASIDE_PREFIX}ckpt-*")):
        path = root / _tag_name(aside)
        if (aside / MANIFEST).is_file() and not (path / MANIFEST).is_file():
            shutil.rmtree(path, ignore_errors=True)
            os.rename(aside, path)
        else:
            shutil.rmtree(aside, ignore_errors=True)
    _fsync_dir(root)


def complete_checkpoints(root: Path) -> list[Path]:
    """Checkpoint directories with a manifest, newest first (not yet checked against it).

    ``ckpt-<tag>`` directories; an aside one (``.old-ckpt-<tag>-*``) stands in for its tag only while
    that tag has no complete directory: during a swap, or after a writer was killed in one.
    Temporary directories are never listed.
    """
    found = {p.name: p for p in root.glob("ckpt-*") if (p / MANIFEST).is_file()}
    for aside in sorted(root.glob(f"{ASIDE_PREFIX}ckpt-*")):
        if (aside / MANIFEST).is_file():
            found.setdefault(_tag_name(aside), aside)
    return [found[name] for name in sorted(found, reverse=True)]


def _read_checked(path: Path, max_bytes: int) -> tuple[bytes, bytes, dict[str, Any]]:
    manifest_path = path / MANIFEST
    if manifest_path.stat().st_size > 1024 * 1024:
        raise CheckpointError(f"{manifest_path}: larger than a manifest can be")
    try:
        manifest = json.loads(manifest_path.read_text())
        parts = manifest["parts"]
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{manifest_path}: unreadable manifest ({exc})") from None
    if manifest.get("schema") != SCHEMA_VERSION:
        raise CheckpointError(f"{manifest_path}: schema version {manifest.get('schema')!r}, this code reads "
                              f"{SCHEMA_VERSION}")
    blobs = {}
    for name in PARTS:
        part = path / name
        if name not in parts or not part.is_file():
            raise CheckpointError(f"{part}: missing")
        if part.stat().st_size > max_bytes:
            raise CheckpointError(f"{part}: {part.stat().st_size} bytes, more than checkpoint.max_bytes={max_bytes}")
        data = part.read_bytes()
        if hashlib.sha256(data).hexdigest() != parts[name].get("sha256"):
            raise CheckpointError(f"{part}: sha256 does not match the manifest (truncated or corrupted)")
        blobs[name] = data
    try:
        driver = json.loads(blobs["driver.json"])
    except ValueError as exc:
        raise CheckpointError(f"{path / 'driver.json'}: not JSON ({exc})") from None
    return blobs["learner.pt"], blobs["replay.msgpack"], driver


def latest_checkpoint(root: Path, max_bytes: int) -> Checkpoint:
    """The newest complete checkpoint under ``root``; a damaged newest one falls back to the one before."""
    problems = []
    for path in complete_checkpoints(root):
        try:
            return Checkpoint(path, *_read_checked(path, max_bytes))
        except (CheckpointError, OSError) as exc:
            problems.append(str(exc))
    detail = f": {'; '.join(problems)}" if problems else ""
    raise CheckpointError(f"no complete checkpoint in {root}{detail}")


# ----------------------------------------------------------------------------- the acting network alone (best)

ACTING_KIND = "a2cper-acting"
ACTING_SCHEMA = 1
BEST = "best"
ACTING_FILE = "acting.pt"
ACTING_MAX_BYTES = 256 * 1024**2


class ActingCheckpoint(NamedTuple):
    """The acting network's ``state_dict`` and what it was trained on (``meta``: env_id, algo, config, ...)."""

    path: Path
    state: dict[str, torch.Tensor]
    meta: dict[str, Any]


def save_acting(state: dict[str, Any], meta: dict[str, Any]) -> bytes:
    """``torch.save`` bytes of the acting network (tensors or numpy arrays) and its ``meta`` (plain values)."""
    # torch.tensor copies: a published weights' numpy arrays are read-only
    tensors = {k: v.detach().cpu().clone() if isinstance(v, torch.Tensor) else torch.tensor(v)
               for k, v in state.items()}
    buf = io.BytesIO()
    torch.save({"kind": ACTING_KIND, "schema": ACTING_SCHEMA, "meta": meta, "state_dict": tensors}, buf)
    return buf.getvalue()


def write_best(root: Path, state: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Writes ``root/best/acting.pt`` atomically, then ``best.json`` (its meta and sha256) for people to read."""
    path = root / BEST
    path.mkdir(parents=True, exist_ok=True)
    data = save_acting(state, meta)
    write_atomic(path / ACTING_FILE, data)
    info = {"schema": ACTING_SCHEMA, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data), **meta}
    write_atomic(path / "best.json", (json.dumps(info, indent=2, default=str) + "\n").encode())
    return path


def read_acting(path: Path, max_bytes: int = ACTING_MAX_BYTES) -> ActingCheckpoint:
    """Reads an ``acting.pt`` (or the directory holding it) with ``torch.load(weights_only=True)``.

    Raises:
        CheckpointError: missing, too large, not an acting-network file, another schema, or a sha256
            that disagrees with the ``best.json`` beside it.
    """
    file = path / ACTING_FILE if path.is_dir() else path
    if not file.is_file():
        raise CheckpointError(f"{file}: missing")
    if file.stat().st_size > max_bytes:
        raise CheckpointError(f"{file}: {file.stat().st_size} bytes, more than an acting network can be ({max_bytes})")
    data = file.read_bytes()
    sidecar = file.parent / "best.json"
    if sidecar.is_file() and sidecar.stat().st_size < 1024 * 1024:
        try:
            expected = json.loads(sidecar.read_text()).get("sha256")
        except (ValueError, AttributeError):
            expected = None
        if expected is not None and expected != hashlib.sha256(data).hexdigest():
            raise CheckpointError(f"{file}: sha256 does not match {sidecar.name} (truncated or corrupted)")
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a file it then refuses
            warnings.simplefilter("ignore")
            doc = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # weights_only refuses pickled objects; truncated files fail to parse
        raise CheckpointError(f"{file}: not a loadable acting network ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
    if not isinstance(doc, dict) or doc.get("kind") != ACTING_KIND:
        raise CheckpointError(f"{file}: not an acting-network file")
    if doc.get("schema") != ACTING_SCHEMA:
        raise CheckpointError(f"{file}: schema version {doc.get('schema')!r}, this code reads {ACTING_SCHEMA}")
    state, meta = doc.get("state_dict"), doc.get("meta")
    if not isinstance(state, dict) or not isinstance(meta, dict):
        raise CheckpointError(f"{file}: no state_dict or meta")
    return ActingCheckpoint(file, state, meta)
