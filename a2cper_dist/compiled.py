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

import shutil
import threading
import time
from typing import Any, Callable

import torch

MODES = ("eager", "blocking", "background")
CXX = ("g++", "c++", "clang++")
"""Inductor compiles CPU kernels with one of these; without one a CPU compile would fail after seconds of tracing."""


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
        try:
            twin = torch.compile(self.fn, **self._options)
            out = twin(*args)
            if backward:
                first = out[0] if isinstance(out, (tuple, list)) else out
                first.backward()
            self.seconds = time.perf_counter() - t0
            self.twin = twin
        except Exception as exc:  # a compile failure costs speed, never the run
            self.error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}"
            self.seconds = time.perf_counter() - t0

    def status(self) -> str:
        """``eager``, ``compiling``, ``compiled in N s`` or ``failed: ...``."""
        if self.twin is not None:
            return f"compiled in {self.seconds:.1f} s"
        if self.error is not None:
            return f"failed: {self.error}"
        return "compiling" if self._thread is not None and self._thread.is_alive() else "eager"
