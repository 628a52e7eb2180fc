"""Distributed bakes on a local Dask cluster of 2 processes (loopback): bit-identical to one
process with the same seed, each worker builds its BVH once, wrong set-ups refused."""

from __future__ import annotations

import os
import shutil

import distributed  # noqa: F401  (a test dependency: a broken install fails, not skips)
import numpy as np
import pytest

import usdrad
from usdrad import distributed as ud
from usdrad.cli import main
from usdrad.errors import UsdradError
from usdrad.methods import pathtrace

STAGES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "stages")
CORNELL = os.path.join(STAGES, "cornell_box.usda")


@pytest.fixture(scope="module")
def client():
    with ud.cluster(workers=2) as c:
        yield c


@pytest.fixture
def executor(client):
    return ud.DaskExecutor(client, ud.recipe_for(CORNELL))


@pytest.fixture
def small_chunks(monkeypatch):
    # Many chunks of a small bake, so that both workers get several; the client plans the
    # chunks, so patching it here patches both bakes alike.
    monkeypatch.setattr(pathtrace, "PATHS_PER_CHUNK", 512)
    monkeypatch.setattr(ud, "PATHS_PER_TASK", 1024)   # two chunks per task: grouping is tested


def _pair(executor, **kw):
    kw = dict(write=False, progress=False, validate=False, level=2, samples=16, seed=7) | kw
    return usdrad.bake(CORNELL, **kw), usdrad.bake(CORNELL, executor=executor, **kw)


def _assert_identical(a, b):
    assert len(a.parts) == len(b.parts)
    for pa, pb in zip(a.parts, b.parts):
        np.testing.assert_array_equal(pa.elements.code, pb.elements.code)
        assert pa.field.values.tobytes() == pb.field.values.tobytes()
        assert pa.field.stderr.tobytes() == pb.field.stderr.tobytes()
    assert a.rays == b.rays


@pytest.mark.slow
def test_constant_bit_identical_and_both_workers_trace(client, executor, small_chunks):
    r0 = client.run(ud.worker_rays, executor.recipe)
    a, b = _pair(executor)
    _assert_identical(a, b)
    gained = [client.run(ud.worker_rays, executor.recipe)[w] - r0[w] for w in r0]
    assert len(gained) == 2 and min(gained) > 0 and sum(gained) == b.rays


@pytest.mark.slow
def test_bilinear_with_per_element_counts_bit_identical(executor, small_chunks):
    # area allocation gives elements different sample counts: several chunk groups
    a, b = _pair(executor, basis="bilinear", allocation="area")
    assert a.provenance["samplesMin"] < a.provenance["samplesMax"]
    _assert_identical(a, b)


@pytest.mark.slow
def test_neyman_default_bit_identical(executor, small_chunks):
    # 64 samples: the default allocation runs its pilot and shares the main pass by it
    a, b = _pair(executor, samples=64)
    assert a.provenance["allocation"] == b.provenance["allocation"] == "neyman"
    assert a.provenance["samplesMin"] < a.provenance["samplesMax"]
    _assert_identical(a, b)


def test_adaptive_bit_identical(executor, monkeypatch):
    monkeypatch.setattr(pathtrace, "PATHS_PER_CHUNK", 4096)   # each probe round in a few chunks
    a, b = _pair(executor, adaptive=True, min_level=1, max_level=3, tolerance=0.1)
    assert len(np.unique(a.elements.level)) > 1   # it did refine somewhere
    _assert_identical(a, b)


def test_each_worker_builds_its_engine_once(client, executor):
    executor.warm()
    before = client.run(ud.worker_builds)
    for seed in (1, 2):
        usdrad.bake(CORNELL, write=False, progress=False, validate=False, level=1, samples=4,
                   seed=seed, executor=executor)
    assert client.run(ud.worker_builds) == before


def test_cli_scheduler_writes_the_same_layer(client, tmp_path):
    addr = client.scheduler.address
    args = ["bake", CORNELL, "--level", "2", "--samples", "16", "--seed", "3", "-q",
            "--no-validate"]
    assert main(args + ["-o", str(tmp_path / "local.usda")]) == 0
    assert main(args + ["-o", str(tmp_path / "dask.usda"), "--scheduler", addr]) == 0

    def body(name):   # all but the timings
        text = (tmp_path / name).read_text().splitlines()
        out, timing = [], False
        for line in text:
            timing = timing or "phaseSeconds" in line
            if not timing and "wallSeconds" not in line:
                out.append(line)
            timing = timing and "}" not in line
        return out

    local, dask = body("local.usda"), body("dask.usda")
    assert any("primvars:radiosity" in line for line in local)
    assert local == dask


def test_refusals(client, executor, tmp_path):
    kw = dict(write=False, progress=False, validate=False, level=1, samples=4)
    with pytest.raises(UsdradError, match="pathtrace"):
        usdrad.bake(CORNELL, method="gather", executor=executor, **kw)
    with pytest.raises(UsdradError, match="nodal"):
        usdrad.bake(CORNELL, basis="bilinear-nodal", executor=executor, **kw)
    other = os.path.join(STAGES, "furnace.usda")
    with pytest.raises(UsdradError, match="bound to"):
        usdrad.bake(other, executor=executor, **kw)
    # the root layer changes after the client hashed it: workers refuse to bake it
    copy = tmp_path / "cornell.usda"
    shutil.copy(CORNELL, copy)
    stale = ud.DaskExecutor(client, ud.recipe_for(str(copy)))
    with open(copy, "a") as f:
        f.write("\n# edited\n")
    with pytest.raises(UsdradError, match="differs"):
        usdrad.bake(str(copy), executor=stale, **kw)
    with pytest.raises(UsdradError, match="exactly one"):
        with ud.cluster():
            pass
