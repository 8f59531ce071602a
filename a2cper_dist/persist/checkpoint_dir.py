"""The checkpoint directory: complete checkpoints swapped into place, older ones pruned, the newest read back.

``RUN_DIR/checkpoints/ckpt-<env_steps>/`` holds the learner (``learner_codec``), the replay
snapshot and the driver's counters, with a manifest (the sha256 of each part) written last, in a
directory that is renamed into place once complete. ``swap_in`` and ``clean_up`` also keep
``best/`` (``best.py``) whole.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any, NamedTuple

from a2cper_dist.persist.errors import CheckpointError
from a2cper_dist.persist.serialization import fsync_dir, write_atomic

CHECKPOINT_LAYOUT_VERSION = 2
"""The layout of a ``ckpt-*`` directory (its parts and the manifest's fields), recorded in the manifest."""
MANIFEST = "manifest.json"
PARTS = ("learner.pt", "replay.msgpack", "driver.json")


class Checkpoint(NamedTuple):
    """A complete checkpoint as bytes: the learner, the replay and the driver's counters."""

    path: Path
    learner: bytes
    replay: bytes
    driver: dict[str, Any]


TMP_PREFIX = ".tmp-"
"""A directory being written: ``.tmp-ckpt-<tag>-<random>`` (or ``.tmp-best-<random>``), swapped in once complete."""
ASIDE_PREFIX = ".old-"
"""The directory a swap replaces, set aside for the moment of the swap: ``.old-ckpt-<tag>-<random>``."""


def write_checkpoint(root: Path, tag: int, learner: bytes, replay: bytes, driver: dict[str, Any], keep: int,
                     max_bytes: int | None = None) -> Path:
    """Writes ``root/ckpt-<tag>``: into a new temporary directory, then renamed into place; never rewritten in place.

    Each part is written atomically, then the manifest (schema, sha256 of each part) last, all in
    ``.tmp-ckpt-<tag>-*``; only a complete one is renamed to ``ckpt-<tag>``. A checkpoint already
    under that tag (a final one at a periodic one's env steps, a stop right after ``--resume``) is
    renamed aside first and deleted only once the new one is in, so a writer killed at any moment
    leaves a complete checkpoint of the tag for ``latest_checkpoint``. What a killed writer left
    (temporary or aside directories) is cleaned up here, before writing. Only after the new one is in
    are older checkpoints beyond ``keep`` deleted.

    Args:
        max_bytes: the run's ``checkpoint.max_bytes``: a part larger than it could never be read
            back, so such a checkpoint is refused before anything is written.

    Raises:
        CheckpointError: a part larger than ``max_bytes``.
    """
    blobs = {"learner.pt": learner, "replay.msgpack": replay, "driver.json": json.dumps(driver).encode()}
    for name, data in blobs.items():
        if max_bytes is not None and len(data) > max_bytes:
            raise CheckpointError(f"{name} would be {len(data):,} bytes, more than checkpoint.max_bytes={max_bytes:,} "
                                  "lets --resume read back: not written; raise it (--set checkpoint.max_bytes=N)")
    root.mkdir(parents=True, exist_ok=True)
    clean_up(root, "ckpt-*")
    path = root / f"ckpt-{tag:012d}"
    manifest = {"schema": CHECKPOINT_LAYOUT_VERSION,
                "parts": {n: {"sha256": hashlib.sha256(d).hexdigest(), "bytes": len(d)} for n, d in blobs.items()}}
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f"{TMP_PREFIX}{path.name}-"))
    try:  # an incomplete checkpoint leaves nothing behind (a full disk gets space back)
        for name, data in blobs.items():
            write_atomic(tmp / name, data)
        write_atomic(tmp / MANIFEST, json.dumps(manifest, indent=2).encode())
        swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    complete = [p for p in sorted(root.glob("ckpt-*")) if (p / MANIFEST).exists()]
    for old in complete[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return path


def swap_in(new: Path, path: Path) -> None:
    """Renames the complete directory ``new`` to ``path``; one already there is set aside, then deleted.

    Between the two renames only the aside directory (``.old-<name>-<random>``) holds ``path``'s
    content: readers fall back to it, and ``clean_up`` puts it back if the writer was killed there.
    """
    if not path.exists():
        os.rename(new, path)
        fsync_dir(path.parent)
        return
    aside = path.parent / f"{ASIDE_PREFIX}{path.name}-{uuid.uuid4().hex[:8]}"
    os.rename(path, aside)  # from here until the next rename, readers read ``aside``
    try:
        os.rename(new, path)
    except BaseException:
        os.rename(aside, path)
        raise
    fsync_dir(path.parent)
    shutil.rmtree(aside, ignore_errors=True)


def aside_name(aside: Path) -> str:
    """``ckpt-<tag>`` of an aside directory ``.old-ckpt-<tag>-<random>`` (``best`` of ``.old-best-<random>``)."""
    return aside.name[len(ASIDE_PREFIX):].rsplit("-", 1)[0]


def clean_up(root: Path, pattern: str, complete_file: str = MANIFEST) -> None:
    """Deletes what a killed writer of ``root/<pattern>`` left; an aside directory whose name has no complete
    one (holding ``complete_file``) goes back in place."""
    for tmp in root.glob(f"{TMP_PREFIX}{pattern}"):
        shutil.rmtree(tmp, ignore_errors=True)
    for aside in sorted(root.glob(f"{ASIDE_PREFIX}{pattern}")):
        path = root / aside_name(aside)
        if (aside / complete_file).is_file() and not (path / complete_file).is_file():
            shutil.rmtree(path, ignore_errors=True)
            os.rename(aside, path)
        else:
            shutil.rmtree(aside, ignore_errors=True)
    fsync_dir(root)


def complete_checkpoints(root: Path) -> list[Path]:
    """Checkpoint directories with a manifest, newest first (not yet checked against it).

    ``ckpt-<tag>`` directories; an aside one (``.old-ckpt-<tag>-*``) stands in for its tag only while
    that tag has no complete directory: during a swap, or after a writer was killed in one.
    Temporary directories are never listed.
    """
    found = {p.name: p for p in root.glob("ckpt-*") if (p / MANIFEST).is_file()}
    for aside in sorted(root.glob(f"{ASIDE_PREFIX}ckpt-*")):
        if (aside / MANIFEST).is_file():
            found.setdefault(aside_name(aside), aside)
    return [found[name] for name in sorted(found, reverse=True)]


def read_checked(path: Path, max_bytes: int) -> tuple[bytes, bytes, dict[str, Any]]:
    """The learner bytes, replay bytes and driver counters of the checkpoint directory ``path``.

    Raises:
        CheckpointError: an unreadable manifest, another layout version, a part missing, larger than
            ``max_bytes`` or whose sha256 disagrees with the manifest, or a driver part that is not JSON.
    """
    manifest_path = path / MANIFEST
    if manifest_path.stat().st_size > 1024 * 1024:
        raise CheckpointError(f"{manifest_path}: larger than a manifest can be")
    try:
        manifest = json.loads(manifest_path.read_text())
        parts = manifest["parts"]
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{manifest_path}: unreadable manifest ({exc})") from None
    if manifest.get("schema") != CHECKPOINT_LAYOUT_VERSION:
        raise CheckpointError(f"{manifest_path}: manifest schema version {manifest.get('schema')!r} (the checkpoint "
                              f"layout), this code reads {CHECKPOINT_LAYOUT_VERSION}")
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
            return Checkpoint(path, *read_checked(path, max_bytes))
        except (CheckpointError, OSError) as exc:
            problems.append(str(exc))
    detail = f": {'; '.join(problems)}" if problems else ""
    raise CheckpointError(f"no complete checkpoint in {root}{detail}")
