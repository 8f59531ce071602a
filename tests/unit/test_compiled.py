"""The compiled twin: calls it was not compiled for never recompile inline and never fail the run; and
inductor's cache: a kernel or header that a killed compiler left half built is found and rebuilt.

Each compile runs in its own process with its own inductor cache and header folder (under tmp_path),
so the machine's shared cache is never touched.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from a2cper_dist.nn.compiled import repair_inductor_cache

COMPILE = """
import sys
from torch._inductor import codecache
headers = sys.argv[1]
codecache._HEADER_DIR, codecache._HEADER_LOCK_DIR = headers, headers + "/locks"
import torch
from a2cper_dist.nn.compiled import Compiled
scale, repair = float(sys.argv[2]), sys.argv[3] == "repair"
if not repair:
    import a2cper_dist.nn.compiled as c
    c.repair_inductor_cache = lambda *a: []
fn = Compiled(lambda x: (x * scale + 1).sin(), "blocking", torch.device("cpu"), "test")
fn.warm_up((torch.ones(64),), backward=False)
print(fn.status())
"""


CALLS = """
import json, logging, sys
from torch._inductor import codecache
headers = sys.argv[1]
codecache._HEADER_DIR, codecache._HEADER_LOCK_DIR = headers, headers + "/locks"
import torch
import torch._inductor.compile_fx as compile_fx
from a2cper_dist.nn.compiled import Compiled

lines = []
handler = logging.Handler()
handler.emit = lambda record: lines.append(record.getMessage())
logging.getLogger("a2cper_dist.nn.compiled").addHandler(handler)
scale = [2.0]

def rowwise(p, x, y):
    return (x * p * scale[0]).sum(-1).tanh() + y  # rows independent, like the learner's targets

p, x, y = torch.randn(3), torch.randn(8, 3), torch.randn(8)
fn = Compiled(rowwise, "blocking", torch.device("cpu"), "rowwise", pad_rows=True)
fn.warm_up((p, x, y), backward=False)
compiles = []

def gone(*args, **kwargs):  # from here on every compile fails, as with a compiler removed or a cache broken
    compiles.append(1)
    raise RuntimeError("no compiler here")

compile_fx.compile_fx = gone
out = {"warm_up": fn.status()}

def call(name, *args, grad=False):
    with torch.set_grad_enabled(grad):
        got, want = fn(*args), rowwise(*args)
    out[name] = {"close": bool(torch.allclose(got, want, atol=1e-6)), "shape": list(got.shape),
                 "compiles": len(compiles), "status": fn.status(), "eager_calls": fn.eager_calls, "lines": list(lines)}

with torch.no_grad():
    call("same", p, x, y)
    call("fewer_rows", p, x[:5], y[:5])
    call("more_rows", p, torch.randn(11, 3), torch.randn(11))
call("grad_on", p, x, y, grad=True)
scale[0] = 3.0  # dynamo guards this constant: the twin itself recompiles, and the compiler is gone
with torch.no_grad():
    call("recompile_fails", p, x, y)
    call("after", p, x[:5], y[:5])
print(json.dumps(out))
"""


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache"), "TORCHINDUCTOR_FX_GRAPH_CACHE": "0"}


@pytest.fixture(scope="module")
def calls(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One process: a row-wise function compiled on 8 rows, then called in ways it was not compiled for."""
    if not shutil.which("g++"):
        pytest.skip("inductor's CPU code needs g++")
    tmp = tmp_path_factory.mktemp("calls")
    out = subprocess.run([sys.executable, "-c", CALLS, str(tmp / "headers")], check=False, env=_env(tmp),
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["warm_up"].startswith("compiled in"), result
    return result


def test_fewer_rows_run_compiled_padded_to_the_compiled_rows(calls: dict) -> None:
    for name in ("same", "fewer_rows"):
        assert calls[name]["close"] and calls[name]["compiles"] == 0 and calls[name]["eager_calls"] == 0, calls[name]
        assert calls[name]["status"].startswith("compiled in") and calls[name]["lines"] == [], calls[name]
    assert calls["fewer_rows"]["shape"] == [5]


def test_calls_unlike_the_compiled_ones_run_eager_with_one_line_not_a_recompile(calls: dict) -> None:
    more, grad = calls["more_rows"], calls["grad_on"]
    assert more["close"] and more["shape"] == [11] and more["compiles"] == 0 and more["eager_calls"] == 1, more
    assert len(more["lines"]) == 1 and "runs eager" in more["lines"][0] and "11x3" in more["lines"][0], more
    assert grad["close"] and grad["compiles"] == 0 and grad["eager_calls"] == 2 and grad["lines"] == more["lines"]
    assert grad["status"].startswith("compiled in")  # the twin still serves the calls it fits


def test_a_compile_failure_at_call_time_falls_back_to_eager_with_one_line(calls: dict) -> None:
    failed, after = calls["recompile_fails"], calls["after"]
    assert failed["compiles"] == 1 and failed["close"] and failed["shape"] == [8], failed
    assert failed["status"].startswith("failed: at call time: BackendCompilerFailed"), failed
    assert len(failed["lines"]) == 2 and "eager from now on" in failed["lines"][1], failed
    assert "\n" not in failed["lines"][1] and "no compiler here" in failed["lines"][1]
    assert after["close"] and after["shape"] == [5] and after["compiles"] == 1 and after["lines"] == failed["lines"]


def _compile(tmp_path: Path, scale: float, repair: bool) -> str:
    """Compiles a kernel not in the cache yet (a new ``scale``); returns Compiled.status()."""
    out = subprocess.run([sys.executable, "-c", COMPILE, str(tmp_path / "headers"), str(scale),
                          "repair" if repair else "plain"], check=False, env=_env(tmp_path), capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


def _write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


@pytest.mark.skipif(not shutil.which("g++"), reason="inductor's CPU code needs g++")
def test_a_kernel_left_half_built_breaks_compiles_until_repaired(tmp_path: Path) -> None:
    assert _compile(tmp_path, 2.0, repair=True).startswith("compiled in")
    kernels = list((tmp_path / "cache").glob("??/*.main.so"))  # not the CPU-feature probe
    assert kernels
    for so in kernels:  # what a compiler killed while linking leaves: an empty library and its build folder
        so.write_bytes(b"")
        (so.parent / f"{so.name[:-3]}_CxxBuild").mkdir()
    broken = _compile(tmp_path, 2.0, repair=False)
    assert broken.startswith("failed:") and "ImportError" in broken and ".main.so" in broken, broken
    assert _compile(tmp_path, 2.0, repair=True).startswith("compiled in")
    assert all(so.read_bytes().startswith(b"\x7fELF") for so in kernels)
    assert not list((tmp_path / "cache").glob("??/*_CxxBuild"))


def test_repair_removes_only_unfinished_builds_nobody_is_working_on(tmp_path: Path) -> None:
    from filelock import FileLock

    good = _write(tmp_path / "cgood.h.gch", b"gpch+014 rest")
    left = _write(tmp_path / "cleft.h.gch", b"gpcWrite partial")
    busy = _write(tmp_path / "cbusy.h.gch", b"gpcWrite partial")
    empty = _write(tmp_path / "ab" / "cempty.main.so", b"")
    linked = _write(tmp_path / "ab" / "clinked.main.so", b"\x7fELF but cut short")
    (tmp_path / "ab" / "clinked.main_CxxBuild").mkdir()
    source = _write(tmp_path / "ab" / "clinked.main.cpp", b"// kept")
    (tmp_path / "locks").mkdir()
    with FileLock(str(tmp_path / "locks" / "cbusy.lock")):  # another process is building this one
        assert sorted(repair_inductor_cache([tmp_path])) == ["cempty.main.so", "cleft.h.gch", "clinked.main.so"]
    assert good.exists() and busy.exists() and source.exists()
    assert not (left.exists() or empty.exists() or linked.exists())
    assert not (tmp_path / "ab" / "clinked.main_CxxBuild").exists()
    assert repair_inductor_cache([tmp_path]) == ["cbusy.h.gch"]
    assert repair_inductor_cache([tmp_path / "missing"]) == []


def test_what_the_function_memoizes_on_its_first_call_is_made_before_the_trace(monkeypatch) -> None:
    """A cache that the function fills on its first call, filled during the trace instead (by it, or by an eager
    update on another thread), failed the compile: an eager call comes first."""
    import torch

    import a2cper_dist.nn.compiled as c

    memo: dict[str, int] = {}
    seen: list[dict[str, int]] = []

    def fn(x: torch.Tensor) -> torch.Tensor:
        memo.setdefault("layout", 1)
        return x + memo["layout"]

    def fake_compile(f, **kwargs):
        seen.append(dict(memo))
        return f

    monkeypatch.setattr(c.torch, "compile", fake_compile)
    monkeypatch.setattr(c.shutil, "which", lambda name: "/usr/bin/" + name)
    compiled = c.Compiled(fn, "blocking", torch.device("cpu"), "memo")
    compiled.warm_up((torch.ones(4),), backward=False)
    assert seen == [{"layout": 1}] and compiled.status().startswith("compiled")


def test_a_background_compile_runs_at_a_lower_priority(monkeypatch) -> None:
    """The thread that compiles in the background (and so the C++ builds it forks) runs at ``COMPILE_NICE``,
    ``A2CPER_COMPILE_NICE`` another value; the caller's thread keeps its own."""
    import threading

    from a2cper_dist.nn import compiled

    if not hasattr(os, "setpriority"):
        pytest.skip("no per-thread priorities here")
    seen: dict[str, int] = {}

    def probe(name: str) -> None:
        compiled.lower_priority()
        seen[name] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def in_thread(name: str) -> None:
        t = threading.Thread(target=probe, args=(name,))
        t.start()
        t.join()

    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    monkeypatch.delenv("A2CPER_COMPILE_NICE", raising=False)
    in_thread("default")
    monkeypatch.setenv("A2CPER_COMPILE_NICE", "7")
    in_thread("seven")
    monkeypatch.setenv("A2CPER_COMPILE_NICE", "0")
    in_thread("off")
    assert seen == {"default": max(mine, compiled.COMPILE_NICE), "seven": max(mine, 7), "off": mine}
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine
