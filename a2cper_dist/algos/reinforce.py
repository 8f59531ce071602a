"""REINFORCE with a learned baseline (Williams 1992): Monte-Carlo returns, on-policy.

The same loss as ``ac`` (``policy_gradient_loss``); what differs is the return. Each
transition's return runs to the end of its episode (the env workers' n is the env's time
limit: ``acting.n_step``), so nothing is bootstrapped from V, except after a time-limit truncation, where the
episode did not really end and ``V`` of the last state stands in for the rest.
"""

from __future__ import annotations

from a2cper_dist.algos.ac import AC
from a2cper_dist.algos.defaults import DEFAULTS


class REINFORCE(AC):
    name = "reinforce"
    defaults = DEFAULTS["reinforce"]
