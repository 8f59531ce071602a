"""Checkpoints, in three rooms; this module keeps the old import path working.

- ``learner_codec``: the learner's part (networks, optimizer, counters, RNG), ``torch.load(weights_only=True)``;
- ``checkpoint_dir``: ``ckpt-<env_steps>/`` written whole and swapped into place, pruned, read back checked;
- ``best``: ``best/``, the acting network at the highest greedy evaluation.
"""

from a2cper_dist.persist.best import (
    ACTING_FILE,
    ACTING_KIND,
    ACTING_MAX_BYTES,
    ACTING_SCHEMA,
    BEST,
    BEST_JSON,
    ActingCheckpoint,
    best_dir,
    best_return,
    read_acting,
    save_acting,
    write_best,
)
from a2cper_dist.persist.checkpoint_dir import (
    ASIDE_PREFIX,
    CHECKPOINT_LAYOUT_VERSION,
    MANIFEST,
    PARTS,
    TMP_PREFIX,
    Checkpoint,
    complete_checkpoints,
    latest_checkpoint,
    read_checked,
    write_checkpoint,
)
from a2cper_dist.persist.errors import CheckpointError
from a2cper_dist.persist.learner_codec import (
    LEARNER_KIND,
    LEARNER_STATE_VERSION,
    learner_on_cpu,
    learner_state,
    load_learner,
    save_learner,
)

__all__ = [
    "ACTING_FILE", "ACTING_KIND", "ACTING_MAX_BYTES", "ACTING_SCHEMA", "ASIDE_PREFIX", "BEST", "BEST_JSON",
    "CHECKPOINT_LAYOUT_VERSION", "LEARNER_KIND", "LEARNER_STATE_VERSION", "MANIFEST", "PARTS", "TMP_PREFIX",
    "ActingCheckpoint", "Checkpoint", "CheckpointError", "best_dir", "best_return", "complete_checkpoints",
    "latest_checkpoint", "learner_on_cpu", "learner_state", "load_learner", "read_acting", "read_checked",
    "save_acting", "save_learner", "write_best", "write_checkpoint",
]
