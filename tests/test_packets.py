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
from usdrad import bases, mesh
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
    assert packets._compare_check(eng.tracer, np.random.default_rng(9), eng.packets.width) is None
    eng.close()


@pytest.mark.parametrize("width", packets.WIDTHS)
def test_canaries_catch_a_struct_larger_than_assumed(cornell, width):
    tr = cornell.tracer
    ps = packets.PacketScene(*tr.buffers, width=width)
    try:
        k = int(np.argmax(tr.area))
        o = tr.triangles[k].mean(axis=0) + np.sqrt(tr.area[k]) * tr.normal[k]
        sizes = packets.struct_sizes(width)
        assert packets._canary_check(ps, o, -tr.normal[k]) is None
        # an RTCRayHit assumed to end before geomID: Embree's write of it lands in the canaries
        bad = (18,) + sizes[1:]
        assert "past the 72 bytes" in packets._canary_check(ps, o, -tr.normal[k], bad)
        bad_n = sizes[:2] + (17 * width,) + sizes[3:]
        assert f"RTCRayHit{width}" in packets._canary_check(ps, o, -tr.normal[k], bad_n)
    finally:
        ps.close()


@pytest.mark.parametrize("width", packets.WIDTHS)
def test_both_widths_answer_as_embreex_does(monkeypatch, width):
    monkeypatch.setenv("USDRAD_PACKET_WIDTH", str(width))
    eng = Engine.build(read_stage(f"{STAGES}/cornell_box.usda"))
    try:
        assert eng.packets is not None and eng.packets.width == width
        assert packets._compare_check(eng.tracer, np.random.default_rng(3), width) is None
    finally:
        eng.close()


def test_the_width_is_the_cpu_s_native_one(cornell):
    ps = cornell.packets
    assert ps.width in packets.WIDTHS
    if ps.native[16]:
        assert ps.width == 16
    elif ps.native[8]:
        assert ps.width == 8


@pytest.mark.parametrize("width", packets.WIDTHS)
def test_packet_scratch_is_aligned_and_shadow_packets_have_a_ray_hit_s_room(cornell, width):
    # Embree 4 without a native path of the packet's width runs rtcOccludedN lane by lane
    # on the packet read as an RTCRayHitN and writes it back whole: the 36 N bytes after the
    # RTCRayN must be the packet's own, or two threads corrupt each other's heap (seen as
    # crashes and differing bakes on an AMD EPYC)
    w = width
    ps = packets.PacketScene(*cornell.tracer.buffers, width=width)
    hf, hi, rf, ri, valid = ps.buffers()
    ps.close()
    for view, words in ((hi, packets.RAYHIT_FIELDS * w), (ri, packets.RAYHIT_FIELDS * w),
                        (valid, w)):
        assert view.ctypes.data % 64 == 0
        base = view.base
        while getattr(base, "base", None) is not None:
            base = base.base
        assert base.ctypes.data + base.nbytes - view.ctypes.data >= 4 * words
    assert ri.shape == (packets.RAY_FIELDS * w,) and rf.ctypes.data == ri.ctypes.data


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
@pytest.mark.slow
def test_bakes_are_identical_with_and_without_packets(tmp_path, method):
    """The compiled loops with packets of either width and the Python loops over embreex
    give the same numbers (a fresh process for each: the switches are read when an engine
    is built)."""
    code = ("import sys, numpy as np, usdrad; r = usdrad.bake(sys.argv[1], write=False, "
            f"method='{method}', level=3, samples=32, seed=4, progress=False); "
            "np.save(sys.argv[2], np.concatenate([r.field.values, r.field.stderr])); "
            "print(r.rays)")
    out = {}
    runs = {"off": dict(USDRAD_NO_PACKETS="1"),
            **{str(w): dict(USDRAD_NO_PACKETS="0", USDRAD_PACKET_WIDTH=str(w))
               for w in packets.WIDTHS}}
    for name, flags in runs.items():
        env = dict(os.environ, **flags)
        path = str(tmp_path / f"{name}.npy")
        rays = subprocess.run([sys.executable, "-c", code, f"{STAGES}/cornell_box.usda", path],
                              env=env, capture_output=True, text=True, check=True).stdout
        out[name] = (np.load(path), int(rays.split()[-1]))
    for w in packets.WIDTHS:
        assert np.array_equal(out[str(w)][0], out["off"][0])
        assert out[str(w)][1] == out["off"][1]   # and the same rays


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
    sampled_field(cornell, el, None, bases.CONSTANT, 4, seed=2)
    assert cornell.tracer._embree is None
