"""The first bake after an install compiles numba's kernels (about 20 s, 72 s on a loaded
machine): ``usdrad bake`` says so once, on stderr, when the fused loops' cache is cold."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest
from support.hostile import FAST, good_stage

from usdrad.cli.bake_command import NOTICE, kernels_cold, notice_on_first_compile

KERNEL = "from numba import njit\n\n\n@njit(cache=True)\ndef step(x):\n    return x + 1\n"


def _load(path):
    """A fresh import of the scratch module at ``path`` (new dispatchers, as a new process
    would make)."""
    spec = importlib.util.spec_from_file_location("scratch_kernel", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cold_until_numba_has_cached_the_loop_then_cold_again_when_its_source_changes(tmp_path):
    path = tmp_path / "scratch_kernel.py"
    path.write_text(KERNEL)
    mod = _load(path)
    assert kernels_cold([mod.step])
    assert mod.step(1) == 2                          # compiles and writes the cache
    assert not kernels_cold([mod.step])
    assert not kernels_cold([_load(path).step])      # the next process loads it
    path.write_text(KERNEL + "# edited\n")
    assert kernels_cold([_load(path).step])          # numba's index is stale: compiles again


def _fake(entries, cpu):
    index = {(("int64",), c, ("h", "h")): "overload" for c in entries}
    return SimpleNamespace(
        _cache=SimpleNamespace(_cache_file=SimpleNamespace(_load_index=lambda: index)),
        targetctx=SimpleNamespace(codegen=lambda: SimpleNamespace(magic_tuple=lambda: cpu)))


def test_an_index_for_another_cpu_is_cold_and_every_loop_counts():
    assert kernels_cold([_fake(["znver4"], "skylake")])
    assert not kernels_cold([_fake(["znver4", "skylake"], "skylake")])
    assert kernels_cold([_fake(["skylake"], "skylake"), _fake([], "skylake")])


def test_the_notice_comes_once_at_the_first_compilation_and_never_for_a_cache_hit(
        tmp_path, capsys):
    from numba.core import event

    path = tmp_path / "scratch_kernel.py"
    path.write_text(KERNEL + "\n\n@njit(cache=True)\ndef other(x):\n    return x * 2\n")
    mod = _load(path)
    with notice_on_first_compile(event, True):
        assert capsys.readouterr().err == ""
        assert mod.step(1) == 2 and mod.other(2) == 4 and mod.step(2.5) == 3.5
    assert capsys.readouterr().err.splitlines() == [NOTICE]
    again = _load(path)                              # a new process: both loaded, not compiled
    with notice_on_first_compile(event, True):
        assert again.step(1) == 2 and again.other(2) == 4
    with notice_on_first_compile(event, False):
        assert _load(tmp_path / "scratch_kernel.py").step(7) == 8
        (tmp_path / "fresh.py").write_text(KERNEL.replace("step", "fresh"))
        assert _load(tmp_path / "fresh.py").fresh(1) == 2
    assert capsys.readouterr().err == ""


def test_a_bake_refused_before_any_kernel_runs_says_only_its_error(tmp_path):
    """Cold cache, missing stage: one error line, no notice (nothing compiles)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    r = subprocess.run([sys.executable, "-m", "usdrad.cli", "bake", str(tmp_path / "no.usda"),
                        *FAST], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.splitlines()) == 1 and r.stderr.startswith("usdrad: error:"), r.stderr


def test_numba_internals_that_moved_mean_no_notice():
    assert not kernels_cold([SimpleNamespace()])
    assert not kernels_cold([object()])


@pytest.mark.slow
def test_the_first_bake_says_it_compiles_and_the_second_does_not(tmp_path):
    """A fresh NUMBA_CACHE_DIR is a first run after install: the notice once, first, then
    none; the kernels really compile (tens of seconds) and are then loaded."""
    src = good_stage(str(tmp_path))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def bake(name):
        r = subprocess.run([sys.executable, "-m", "usdrad.cli", "bake", src, "-o",
                            str(tmp_path / name), *FAST], capture_output=True, text=True,
                           timeout=900, env=env)
        assert r.returncode == 0, r.stderr
        return r.stderr.splitlines()

    first = bake("a.usda")
    assert first.count(NOTICE) == 1 and first[0] == NOTICE, first
    second = bake("b.usda")
    assert NOTICE not in second, second
