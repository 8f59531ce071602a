"""Keep a long-running learner's heap from fragmenting (glibc malloc settings), and read its use.

Why: in the Ray learner, torch's batch-sized buffers are freed and reallocated
while Ray's threads allocate between them. glibc's mmap threshold is dynamic: it
rises to the size of the largest mmapped block freed so far (up to 32 MB), after
which those buffers are carved out of the heap, and the small blocks that land
between them keep the freed space from being reused whole, so the heap keeps
growing. The soak benchmark (learner slowed by ``batch_size=1024, d_model=128,
hidden=256``), with ``stats()`` sampled in the learner, 6 to 9 minutes per setting:

- glibc's dynamic threshold: in use flat at 120 to 160 MB, free-but-kept heap
  9 -> 309 MB; the learner's private memory grew at a fitted 900 MB/h;
- ``malloc_trim(0)`` every 10 s as well: 92 MB/h, the free heap still 404 MB;
- ``MALLOC_ARENA_MAX=1``: free heap 2 -> 170 MB in 100 s, no better;
- threshold fixed at 4 MB: free heap 10 -> 148 MB;
- fixed at 1 MB: free heap 6 -> 23 MB, levelling off (private memory -2 MB from buffer full);
- fixed at 128 kB: under 10 MB.

A block above the threshold costs an mmap and fresh, zeroed pages every time, so a
lower threshold is slower where buffers are large: standalone updates/s (one core) at
1 MB against the dynamic default were unchanged for the default config (256 x 64),
about 10% lower with ``batch_size=1024`` and about 23% lower for the soak's config;
at 128 kB the default config lost 13%. The trim threshold is raised with it (fixing
the mmap threshold would otherwise pin the trim threshold at 128 kB, and handing the
heap's top back after every large free cost the default config 7%).
Where there is no glibc (macOS, musl), nothing is changed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # from glibc's malloc.h
TRIM_THRESHOLD = 64 * 1024 * 1024
"""Free memory kept at the heap's top before it is handed back (glibc's dynamic one reaches up to 64 MB)."""


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _glibc() -> Any | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        if hasattr(libc, "mallinfo2"):
            libc.mallinfo2.restype = _Mallinfo2
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _glibc()


def fix_mmap_threshold(nbytes: int) -> bool:
    """From now on, serve every allocation of ``nbytes`` or more with its own mmap; True when set.

    This turns glibc's dynamic thresholds off; the trim threshold is set to ``TRIM_THRESHOLD``.
    ``nbytes=0`` changes nothing (glibc's dynamic default stays) and returns False.
    """
    if _LIBC is None or nbytes <= 0:
        return False
    return bool(_LIBC.mallopt(M_MMAP_THRESHOLD, nbytes)) and bool(_LIBC.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def stats() -> dict[str, int] | None:
    """Heap bytes over all arenas: ``arena`` (taken from the OS), ``in_use``, ``free`` (kept, not in
    use) and ``mmapped`` (large blocks); None without glibc 2.33's ``mallinfo2``."""
    if _LIBC is None or not hasattr(_LIBC, "mallinfo2"):
        return None
    m = _LIBC.mallinfo2()
    return {"arena": m.arena, "in_use": m.uordblks, "free": m.fordblks, "mmapped": m.hblkhd}
