"""a2cper_dist: A2CPER on a Ray actor-learner runtime."""

__version__ = "0.1.0"
