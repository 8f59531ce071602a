"""A function and its ``torch.compile``'d twin: the twin replaces it once compiled, at once or in the background.

Eager torch spends most of a small network's update in per-op overhead; inductor fuses the
forward and backward into a few C++ loops (``bench.run`` measures both, and the compile
seconds). Compiling costs seconds: tens on a machine whose inductor cache is empty
(``TORCHINDUCTOR_CACHE_DIR``, by default under /tmp), about two once the cache holds the graphs.
``background`` compiles in a daemon thread on example inputs while the caller goes on with
the eager function, so no run waits for a cold compile; the results differ only by float
rounding.

Compiling may cost speed, never the run: the twin is only called on inputs like those it was
compiled on (shapes, dtypes, devices, ``requires_grad``, contiguity, grad mode), so nothing
recompiles inline on the caller's thread. With ``pad_rows`` a call with fewer rows (a Polyak
update landing inside a request, a skipped batch) is padded to the compiled rows and its outputs
cut back; any other call runs eager. A twin that raises runs eager from then on, with one line
in the log. No Ray here.
"""

from __future__ import annotations

import contextlib
import logging
import os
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
_ONE_AT_A_TIME = threading.Lock()
"""Compiles wait for each other: the learner thread then shares the GIL and the cores with one compile, not two,
and the first twin (the loss, the larger share of an update) is ready sooner."""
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


COMPILE_NICE = 19
"""The nice value of a background compile's thread, and so of the C++ builds it starts (a process forked from a
thread takes that thread's nice value on Linux): the learner's own thread, the env workers and the replay get the
cores first, and the compile what they leave. ``A2CPER_COMPILE_NICE`` sets another (0: as the process)."""


def lower_priority() -> None:
    """Lowers the calling thread's priority to ``COMPILE_NICE`` (Linux; elsewhere nothing); never raises it."""
    try:
        nice, me = int(os.environ.get("A2CPER_COMPILE_NICE", COMPILE_NICE)), threading.get_native_id()
        if nice > os.getpriority(os.PRIO_PROCESS, me):
            os.setpriority(os.PRIO_PROCESS, me, nice)
    except (AttributeError, OSError, ValueError):
        pass


def describe_error(exc: BaseException) -> str:
    """One line: the exception's type and its message's first line (with the next where that only says ``raised:``)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    text = lines[0] if not lines[0].endswith(":") or len(lines) == 1 else f"{lines[0]} {lines[1]}"
    return f"{type(exc).__name__}: {text[:400]}"


def _shapes(signature: tuple) -> str:
    return "[" + ", ".join("x".join(map(str, sig[0])) or "scalar" for sig in signature[1:] if sig is not None) + "]"


class Compiled:
    """Calls ``fn``, or its compiled twin once that is ready.

    Args:
        fn: a function of tensors (no Python numbers that change between calls: they would recompile).
        mode: ``eager`` (never compiled), ``blocking`` (``warm_up`` compiles before it returns) or
            ``background`` (``warm_up`` starts a thread; calls stay eager until it is done).
        device: the tensors' device; on CUDA the twin also uses CUDA graphs (``reduce-overhead``).
        name: for ``status``.
        pad_rows: ``fn`` treats the rows (dim 0) of its tensor arguments independently, so a call
            with fewer rows than compiled may be padded with zeros and its outputs cut back to
            its rows (dim 0 of the last tensor argument). Arguments whose shape matches the
            compiled one exactly (parameters) are passed as they are.
    """

    def __init__(self, fn: Callable[..., Any], mode: str, device: torch.device, name: str,
                 cuda_graphs: bool | None = None, pad_rows: bool = False) -> None:
        if mode not in MODES:
            raise ValueError(f"compile mode {mode!r}; expected one of {', '.join(MODES)}")
        self.fn, self.mode, self.name, self.pad_rows = fn, mode, name, pad_rows
        self.twin: Callable[..., Any] | None = None
        self.seconds: float | None = None
        self.error: str | None = None
        self.eager_calls = 0
        """Calls that ran eager although the twin was ready (inputs unlike the compiled ones)."""
        self._thread: threading.Thread | None = None
        self._signature: tuple | None = None
        self._rows: int | None = None  # dim 0 of the last tensor argument the twin was compiled on
        self.cuda_graphs = device.type == "cuda" if cuda_graphs is None else cuda_graphs
        self._options: dict[str, Any] = {"mode": "reduce-overhead" if self.cuda_graphs else "default", "dynamic": False}

    def __call__(self, *args: Any) -> Any:
        twin = self.twin
        if twin is None:
            return self.fn(*args)
        fitted = self._fit(args)
        if fitted is None:
            self._eager_call(args)
            return self.fn(*args)
        call_args, rows = fitted
        try:
            out = self._run(twin, call_args)
        except Exception as exc:  # a compile failure costs speed, never the run
            self.twin, self.error = None, f"at call time: {describe_error(exc)}"
            log.warning("compiled %s failed at call time, eager from now on: %s", self.name, describe_error(exc))
            return self.fn(*args)
        if rows is None:
            return out
        return torch.utils._pytree.tree_map(
            lambda t: t[:rows] if isinstance(t, torch.Tensor) and t.dim() and t.shape[0] == self._rows else t, out)

    def _run(self, twin: Callable[..., Any], args: tuple) -> Any:
        if not self.cuda_graphs:
            return twin(*args)
        # A CUDA graph's outputs live in memory its next replay overwrites: the caller keeps copies.
        torch.compiler.cudagraph_mark_step_begin()
        return torch.utils._pytree.tree_map(lambda t: t.clone() if isinstance(t, torch.Tensor) else t, twin(*args))

    @staticmethod
    def signature(args: tuple) -> tuple:
        """What a call's inputs must share with the compiled ones for the twin to run without recompiling."""
        return (torch.is_grad_enabled(), *((tuple(a.shape), a.dtype, a.device, a.requires_grad, a.is_contiguous())
                                           if isinstance(a, torch.Tensor) else None for a in args))

    def _fit(self, args: tuple) -> tuple[tuple, int | None] | None:
        """``(args, None)`` when ``args`` fit the twin; ``(padded args, rows)`` when padding fits them; else None."""
        compiled = self._signature
        sig = self.signature(args)
        if compiled is None or sig == compiled:
            return args, None
        rows = self._rows
        if not self.pad_rows or rows is None or len(sig) != len(compiled) or sig[0] != compiled[0]:
            return None
        padded, n = [], None
        for a, have, want in zip(args, sig[1:], compiled[1:]):
            if have == want:
                padded.append(a)
                continue
            if have is None or want is None or have[1:] != want[1:] or not have[0] or have[0][1:] != want[0][1:]:
                return None
            if want[0][0] != rows or have[0][0] > rows or n not in (None, have[0][0]):
                return None
            n = have[0][0]
            padded.append(torch.cat([a, a.new_zeros((rows - n, *a.shape[1:]))]))
        return (tuple(padded), n) if n is not None else None

    def _eager_call(self, args: tuple) -> None:
        self.eager_calls += 1
        if self.eager_calls == 1:
            log.warning("compiled %s: a call unlike the compiled ones runs eager (no inline recompile): %s, compiled "
                        "on %s", self.name, _shapes(self.signature(args)), _shapes(self._signature or ()))

    def warm_up(self, example_args: tuple, backward: bool) -> None:
        """Compiles on ``example_args`` (and the backward of the first output when ``backward``).

        With ``backward`` the example call runs with gradients on, else under ``no_grad``: the twin
        serves calls in that grad mode (others run eager).
        """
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
        if self.mode == "background":
            lower_priority()
        if os.environ.get("A2CPER_COMPILE_SERIAL") == "0":
            return self._compile_now(args, backward)
        with _ONE_AT_A_TIME:
            self._compile_now(args, backward)

    def _inductor_options(self) -> Any:
        """Inductor runs one C++ build at a time, not one per core (on 2 cores two builds at once left the
        learner none: ``bench.coldstart``'s ``compile-threads-1`` rows), unless the user set
        ``TORCHINDUCTOR_COMPILE_THREADS``."""
        if self.cuda_graphs or "TORCHINDUCTOR_COMPILE_THREADS" in os.environ:
            return contextlib.nullcontext()
        import torch._inductor.config as inductor_config

        return inductor_config.patch(compile_threads=1)

    def _compile_now(self, args: tuple, backward: bool) -> None:
        t0 = time.perf_counter()
        for attempt in range(2):
            if not self.cuda_graphs:
                repair_inductor_cache()
            try:
                # One eager call first fills what the function memoizes on its first call (``forms._layout``'s
                # parse of the parameter names), so the trace finds it made: a cache filled during the trace, by
                # the trace or by an eager update on the learner's thread, failed the compile ("Guard failed on
                # the same frame it was created": 1-worker runs of bench.solve, whose first update fell inside the
                # background compile). It fails like the compile: the run goes on eager.
                if attempt == 0:
                    with torch.no_grad():
                        self.fn(*args)
                twin = torch.compile(self.fn, **self._options)
                with self._inductor_options(), torch.enable_grad() if backward else torch.no_grad():
                    out = twin(*args)
                    if backward:
                        first = out[0] if isinstance(out, (tuple, list)) else out
                        first.backward()
                    self._signature = self.signature(args)
                    self._rows = next((a.shape[0] for a in reversed(args) if isinstance(a, torch.Tensor) and a.dim()),
                                      None)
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
