"""A function and its ``torch.compile``'d twin: the twin replaces it once compiled, at once or in the background.

Eager torch spends most of a small network's update in per-op overhead; inductor fuses the
forward and backward into a few C++ loops (``bench.run`` measures both, and the compile
seconds). Compiling costs seconds: tens on a machine whose inductor cache is empty
(``TORCHINDUCTOR_CACHE_DIR``, by default under /tmp), about two once the cache holds the graphs.
``background`` compiles in a daemon thread on example inputs while the caller goes on with
the eager function, so no run waits for a cold compile; the results differ only by float
rounding. No Ray here.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

log = logging.getLogger(__name__)

MODES = ("eager", "blocking", "background")
CXX = ("g++", "c++", "clang++")
"""Inductor compiles CPU kernels with one of these; without one a CPU compile would fail after seconds of tracing."""
MAGIC = {".so": b"\x7fELF", ".gch": b"gpch"}
"""What a finished kernel library and a finished precompiled header begin with (GCC writes a header under the
placeholder ``gpcWrite`` and puts ``gpch`` in place last)."""
BUILD_DIR_SUFFIX = "_CxxBuild"
"""Inductor builds ``NAME.so`` / ``NAME.gch`` in ``NAME_CxxBuild`` and removes that folder once the build is done."""


def inductor_cache_dirs() -> list[Path]:
    """Inductor's kernel cache (``TORCHINDUCTOR_CACHE_DIR``) and its precompiled-header folder."""
    try:
        from torch._inductor import codecache
        from torch._inductor.runtime.cache_dir_utils import cache_dir
    except ImportError:
        return []
    dirs = [Path(cache_dir())]
    header_dir = getattr(codecache, "_HEADER_DIR", None)
    return dirs + ([Path(header_dir)] if header_dir else [])


def _unfinished(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(len(MAGIC[path.suffix])) != MAGIC[path.suffix]
    except OSError:
        return False


def repair_inductor_cache(roots: list[Path] | None = None) -> list[str]:
    """Removes the kernels and headers that a killed compiler left half written; returns their names.

    Inductor builds a file once and then trusts any file of that name. A process killed while g++
    wrote one (a Ray actor stopped during its background compile) left, seen here, an empty
    ``.so``: every later compile that needed that kernel failed (``BackendCompilerFailed``), in
    every process of this user, until the file was deleted. A build whose lock another process
    holds is in progress and is left alone. ``roots``: the cache folders (by default inductor's own).
    """
    from filelock import FileLock, Timeout

    removed: list[str] = []
    for root in inductor_cache_dirs() if roots is None else roots:
        if not root.is_dir():
            continue
        suspects: dict[str, list[Path]] = {}  # build name -> what to remove
        for folder in [root, *(d for d in root.iterdir() if len(d.name) == 2 and d.is_dir())]:
            for entry in folder.iterdir():
                if entry.name.endswith(BUILD_DIR_SUFFIX) and entry.is_dir():
                    name = entry.name[:-len(BUILD_DIR_SUFFIX)]
                    suspects.setdefault(name, []).extend([entry, *(folder / f"{name}{ext}" for ext in MAGIC)])
                elif entry.suffix in MAGIC and _unfinished(entry):
                    suspects.setdefault(entry.name[:-len(entry.suffix)], []).append(entry)
        for name, paths in sorted(suspects.items()):
            try:
                with FileLock(str(root / "locks" / f"{name.split('.')[0]}.lock"), timeout=0):
                    for path in paths:
                        if path.is_dir():
                            shutil.rmtree(path, ignore_errors=True)
                        elif path.exists():
                            path.unlink()
                            removed.append(path.name)
            except (OSError, Timeout):
                continue
    if removed:
        log.warning("removed %d half-built inductor file(s): %s", len(removed), ", ".join(removed))
    return removed


def describe_error(exc: BaseException) -> str:
    """One line: the exception's type and its message's first line (with the next where that only says ``raised:``)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    text = lines[0] if not lines[0].endswith(":") or len(lines) == 1 else f"{lines[0]} {lines[1]}"
    return f"{type(exc).__name__}: {text[:400]}"


class Compiled:
    """Calls ``fn``, or its compiled twin once that is ready.

    Args:
        fn: a function of tensors (no Python numbers that change between calls: they would recompile).
        mode: ``eager`` (never compiled), ``blocking`` (``warm_up`` compiles before it returns) or
            ``background`` (``warm_up`` starts a thread; calls stay eager until it is done).
        device: the tensors' device; on CUDA the twin also uses CUDA graphs (``reduce-overhead``).
        name: for ``status``.
    """

    def __init__(self, fn: Callable[..., Any], mode: str, device: torch.device, name: str,
                 cuda_graphs: bool | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"compile mode {mode!r}; expected one of {', '.join(MODES)}")
        self.fn, self.mode, self.name = fn, mode, name
        self.twin: Callable[..., Any] | None = None
        self.seconds: float | None = None
        self.error: str | None = None
        self._thread: threading.Thread | None = None
        self.cuda_graphs = device.type == "cuda" if cuda_graphs is None else cuda_graphs
        self._options = {"mode": "reduce-overhead" if self.cuda_graphs else "default", "dynamic": False}

    def __call__(self, *args: Any) -> Any:
        if self.twin is None:
            return self.fn(*args)
        if not self.cuda_graphs:
            return self.twin(*args)
        # A CUDA graph's outputs live in memory its next replay overwrites: the caller keeps copies.
        torch.compiler.cudagraph_mark_step_begin()
        return torch.utils._pytree.tree_map(lambda t: t.clone() if isinstance(t, torch.Tensor) else t,
                                            self.twin(*args))

    def warm_up(self, example_args: tuple, backward: bool) -> None:
        """Compiles on ``example_args`` (and the backward of the first output when ``backward``)."""
        if self.mode == "eager" or self._thread is not None or self.twin is not None:
            return
        if not self.cuda_graphs and not any(shutil.which(cxx) for cxx in CXX):
            self.error = "no C++ compiler for inductor's CPU code (g++, c++ or clang++)"  # stays eager
            return
        if self.mode == "blocking":
            self._compile(example_args, backward)
            return
        self._thread = threading.Thread(target=self._compile, args=(example_args, backward),
                                        name=f"compile-{self.name}", daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Waits for a background compile; True when the twin is in use."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.twin is not None

    def _compile(self, args: tuple, backward: bool) -> None:
        t0 = time.perf_counter()
        for attempt in range(2):
            if not self.cuda_graphs:
                repair_inductor_cache()
            try:
                twin = torch.compile(self.fn, **self._options)
                out = twin(*args)
                if backward:
                    first = out[0] if isinstance(out, (tuple, list)) else out
                    first.backward()
                self.seconds = time.perf_counter() - t0
                self.twin, self.error = twin, None
                return
            except Exception as exc:  # a compile failure costs speed, never the run
                self.error = describe_error(exc)
                self.seconds = time.perf_counter() - t0
                log.warning("compiling %s failed (attempt %d): %s", self.name, attempt + 1, exc)
                # Once more only when a header was half written meanwhile (another process killed mid-compile).
                if self.cuda_graphs or attempt or not repair_inductor_cache():
                    return

    def status(self) -> str:
        """``eager``, ``compiling``, ``compiled in N s`` or ``failed: ...``."""
        if self.twin is not None:
            return f"compiled in {self.seconds:.1f} s"
        if self.error is not None:
            return f"failed: {self.error}"
        return "compiling" if self._thread is not None and self._thread.is_alive() else "eager"
