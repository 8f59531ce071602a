"""Persistence: checkpoints, their safe serialization, and the run directory."""
