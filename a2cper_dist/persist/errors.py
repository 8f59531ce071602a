"""The one error of every checkpoint part (the learner's codec, the checkpoint directory, the best agent)."""


class CheckpointError(ValueError):
    """A checkpoint part that cannot be used; the message names it and says why."""
