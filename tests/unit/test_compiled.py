"""Inductor's cache: a kernel or header that a killed compiler left half built is found and rebuilt.

Each compile runs in its own process with its own inductor cache and header folder (under tmp_path),
so the machine's shared cache is never touched.
"""

from __future__ import annotations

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


def _compile(tmp_path: Path, scale: float, repair: bool) -> str:
    """Compiles a kernel not in the cache yet (a new ``scale``); returns Compiled.status()."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache"), "TORCHINDUCTOR_FX_GRAPH_CACHE": "0"}
    out = subprocess.run([sys.executable, "-c", COMPILE, str(tmp_path / "headers"), str(scale),
                          "repair" if repair else "plain"], check=False, env=env, capture_output=True, text=True, timeout=300)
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
    assert not (left.exists() or empty.exists() or linked.exists() or (tmp_path / "ab" / "clinked.main_CxxBuild").exists())
    assert repair_inductor_cache([tmp_path]) == ["cbusy.h.gch"]
    assert repair_inductor_cache([tmp_path / "missing"]) == []
