"""Embree packets from compiled code against embreex: the build-time checks, their fallback,
and bakes that are the same number for number either way."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from support.stages import STAGES

import usdrad
from usdrad import mesh
from usdrad.methods.pathtrace import sampled_field
from usdrad.trace import Engine, packets
from usdrad.usd.read import read_stage


@pytest.fixture(scope="module")
def cornell():
    eng = Engine.build(read_stage(f"{STAGES}/cornell_box.usda"))
    yield eng
    eng.close()


def test_packets_open_on_embreex_s_own_library(cornell):
    ps = cornell.packets
    assert ps is not None and 40000 <= ps.version < 50000


@pytest.mark.parametrize("name", ["cornell_box", "instanced", "shadow_edge"])
def test_packets_answer_as_embreex_does(name):
    eng = Engine.build(read_stage(f"{STAGES}/{name}.usda"))
    assert packets._compare_check(eng.tracer, np.random.default_rng(9)) is None
    eng.close()


def test_canaries_catch_a_struct_larger_than_assumed(cornell):
    tr, ps = cornell.tracer, cornell.packets
    k = int(np.argmax(tr.area))
    o = tr.triangles[k].mean(axis=0) + 10 * tr.offset * tr.normal[k]
    assert packets._canary_check(ps, o, -tr.normal[k]) is None
    # an RTCRayHit assumed to end before geomID: Embree's write of it lands in the canaries
    bad = (18,) + packets.SIZES[1:]
    assert "past the 72 bytes" in packets._canary_check(ps, o, -tr.normal[k], bad)
    bad16 = packets.SIZES[:2] + (17 * packets.W,) + packets.SIZES[3:]
    assert "RTCRayHit16" in packets._canary_check(ps, o, -tr.normal[k], bad16)


def test_packet_scratch_is_aligned_and_shadow_packets_have_a_ray_hit_s_room(cornell):
    # Embree 4 without native 16-wide packets (AVX2 CPUs) runs rtcOccluded16 lane by lane
    # on the packet read as an RTCRayHit16 and writes it back whole: the 576 bytes after the
    # RTCRay16 must be the packet's own, or two threads corrupt each other's heap (seen as
    # crashes and differing bakes on an AMD EPYC)
    hf, hi, rf, ri, valid = cornell.packets.buffers()
    for view, words in ((hi, packets.RAYHIT_WORDS), (ri, packets.RAYHIT_WORDS),
                        (valid, packets.W)):
        assert view.ctypes.data % 64 == 0
        base = view.base
        while getattr(base, "base", None) is not None:
            base = base.base
        assert base.ctypes.data + base.nbytes - view.ctypes.data >= 4 * words
    assert ri.shape == (packets.RAY_WORDS,) and rf.ctypes.data == ri.ctypes.data


def test_a_failed_check_falls_back_to_embreex_with_one_warning(monkeypatch):
    monkeypatch.setattr(packets, "_compare_check", lambda *a: "7 of 4096 closest hits differ")
    packets._warned.clear()
    scene = read_stage(f"{STAGES}/cornell_box.usda")
    with pytest.warns(RuntimeWarning, match="7 of 4096") as rec:
        a = Engine.build(scene)
        b = Engine.build(scene)
    assert a.packets is None and b.packets is None
    assert len(rec) == 1
    a.close()
    b.close()


@pytest.mark.parametrize("method", ["pathtrace", "shoot"])
def test_bakes_are_identical_with_and_without_packets(tmp_path, method):
    """The compiled loops with packets and the Python loops over embreex give the same
    numbers (a fresh process for each: the switch is read when an engine is built)."""
    code = ("import sys, numpy as np, usdrad; r = usdrad.bake(sys.argv[1], write=False, "
            f"method='{method}', level=3, samples=32, seed=4, progress=False); "
            "np.save(sys.argv[2], np.concatenate([r.field.values, r.field.stderr])); "
            "print(r.rays)")
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, USDRAD_NO_PACKETS=flag)
        path = str(tmp_path / f"{flag}.npy")
        rays = subprocess.run([sys.executable, "-c", code, f"{STAGES}/cornell_box.usda", path],
                              env=env, capture_output=True, text=True, check=True).stdout
        out[flag] = (np.load(path), int(rays.split()[-1]))
    assert np.array_equal(out["0"][0], out["1"][0])
    assert out["0"][1] == out["1"][1]   # and the same rays


def test_switched_off_by_the_environment(monkeypatch):
    monkeypatch.setenv("USDRAD_NO_PACKETS", "1")
    eng = Engine.build(read_stage(f"{STAGES}/furnace.usda"))
    assert eng.packets is None
    r = usdrad.bake(f"{STAGES}/furnace.usda", write=False, level=1, samples=8, progress=False)
    assert np.all(np.isfinite(r.field.values))
    eng.close()


def test_a_bake_on_packets_never_builds_embreex_s_scene(cornell):
    """embreex copies buffers element by element through Python (seconds for big scenes):
    with packets checked and open, a path-traced estimate leaves it unbuilt."""
    assert cornell.packets is not None and cornell.tracer._embree is None
    el = mesh.uniform(cornell.scene, 1)
    sampled_field(cornell, el, None, "constant", 4, seed=2)
    assert cornell.tracer._embree is None
