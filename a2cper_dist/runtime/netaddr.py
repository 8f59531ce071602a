"""The embedded Ray's node address: 127.0.0.2 where the loopback interface has it, else 127.0.0.1.

Linux routes all of 127.0.0.0/8 to the loopback; a stock macOS has only 127.0.0.1 there, so
a Ray started on 127.0.0.2 cannot bind. Only the default falls back: an explicit ``--node-ip``
is used as given.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

PREFERRED = "127.0.0.2"
"""The default node IP of the embedded Ray (a loopback address of its own keeps it off the network)."""
FALLBACK = "127.0.0.1"
"""Used instead where ``PREFERRED`` is not on the loopback interface."""


def can_bind(host: str) -> bool:
    """Whether a TCP socket can bind to ``host`` (any free port)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind((host, 0))
    except OSError:
        return False
    return True


def node_ip(explicit: str | None, embedded: bool, echo: Callable[[str], None] = print) -> str:
    """The node IP for ``Driver``: ``explicit`` when given; the default otherwise, checked only for an embedded Ray.

    Args:
        explicit: ``--node-ip`` as the user gave it, or None for the default.
        embedded: whether this run starts its own Ray (no ``--address``, not ``--in-process``).
        echo: receives the one line that says the default fell back to ``FALLBACK``.
    """
    if explicit is not None:
        return explicit
    if not embedded or can_bind(PREFERRED):
        return PREFERRED
    echo(f"node ip: {PREFERRED} is not on this machine's loopback interface (as on a stock macOS); "
         f"the embedded Ray uses {FALLBACK}")
    return FALLBACK
