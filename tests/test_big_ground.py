"""Objects of any size on a ground plane of any size: ray offsets follow each hit point's own
floating-point magnitude, not the scene's size (:mod:`usdrad.trace.offsets`).

Each scene holds closed furnace boxes (inward faces, albedo 0.75, emitted radiosity E = 1, so
B = E / (1 - rho) = 4 exactly inside) standing 1 % of their size above an upward ground
quad (albedo 0.5, no emission). Nothing leaves a closed box, so the ground is exactly 0; a ray
offset larger than the gap or the box puts ray origins on the wrong side of a wall (the
ground's rays start inside a box, the box's outside it) and both answers go wrong.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import write_stage

import usdrad

RHO, EXACT = 0.75, 4.0
Z = 4.0


def _box(name, size, centre=(0.0, 0.0, 0.0)):
    """A closed cube of side ``size`` with its faces' fronts inside, its bottom ``size / 100``
    above y = 0 at horizontal ``centre``."""
    cx, _, cz = centre
    h = size / 2
    y0, y1 = size / 100, size / 100 + size
    x0, x1, z0, z1 = cx - h, cx + h, cz - h, cz + h
    corners = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
    faces = []
    for axis in range(3):
        for side in (0, 1):
            plane = ((x0, y0, z0), (x1, y1, z1))[side][axis]
            f = [c for c in corners if c[axis] == plane]
            a, b = [k for k in range(3) if k != axis]
            mid = np.mean(f, axis=0)
            f.sort(key=lambda c: np.arctan2(c[b] - mid[b], c[a] - mid[a]))
            n = np.cross(np.subtract(f[1], f[0]), np.subtract(f[2], f[0]))
            inward = 1.0 if side == 0 else -1.0     # the min face looks up the axis
            faces.append(f if n[axis] * inward > 0 else f[::-1])
    return dict(name=name, faces=faces, albedo=(RHO,) * 3, emission=(1 / np.pi,) * 3)


def _ground(size):
    h = size / 2
    return dict(name="Ground", faces=[[(-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h)]],
                albedo=(0.5,) * 3)


def _bake(path, samples=48, level=1):
    r = usdrad.bake(path, write=False, level=level, samples=samples, seed=5, progress=False,
                    method="pathtrace")
    prim = r.scene.prim[r.elements.patch]
    names = [p.path.rsplit("/", 1)[-1] for p in r.scene.prims]
    return {n: (r.field.values[prim == i], r.field.stderr[prim == i])
            for i, n in enumerate(names)}


def _assert_furnace(v, e, what):
    assert v.size and np.all(np.isfinite(v)), what
    z = (v - EXACT) / np.maximum(e, 1e-12)
    assert np.max(np.abs(z)) < Z, f"{what}: max |z| = {np.max(np.abs(z)):.1f}, " \
        f"values {v.min():.3g} .. {v.max():.3g} (exact {EXACT})"
    assert abs(np.sum(v - EXACT)) < Z * np.sqrt(np.sum(e ** 2)), \
        f"{what}: mean {v.mean():.4g} (exact {EXACT})"


def _assert_dark(v, what):
    assert np.all(v == 0.0), f"{what}: light leaks out of a closed box (max {v.max():.3g})"


@pytest.mark.parametrize("ratio", [1e3, 1e4, 1e5])
def test_a_box_on_a_ground_much_larger_than_itself(tmp_path, ratio):
    path = write_stage(tmp_path / "g.usda", [_box("Box", 1.0), _ground(ratio)])
    out = _bake(path)
    _assert_furnace(*out["Box"], f"unit box on a {ratio:g} ground")
    _assert_dark(out["Ground"][0], f"{ratio:g} ground")


@pytest.mark.parametrize("size", [1e-3, 1.0, 1e3])
def test_objects_from_a_millimetre_to_a_kilometre_on_a_ground_1e4_their_size(tmp_path, size):
    path = write_stage(tmp_path / "s.usda", [_box("Box", size), _ground(1e4 * size)])
    out = _bake(path)
    _assert_furnace(*out["Box"], f"box of {size:g} on a {1e4 * size:g} ground")
    _assert_dark(out["Ground"][0], "ground")


def test_a_millimetre_box_beside_a_metre_box_on_a_kilometre_ground(tmp_path):
    path = write_stage(tmp_path / "t.usda", [
        _box("Big", 1.0), _box("Tiny", 1e-3, centre=(0.51, 0.0, 0.0)), _ground(1e3)])
    out = _bake(path)
    _assert_furnace(*out["Big"], "1 m box")
    _assert_furnace(*out["Tiny"], "1 mm box beside it")
    _assert_dark(out["Ground"][0], "ground")


def test_a_tilted_ground_1e5_the_box_size(tmp_path):
    """The whole scene rotated off the axes and moved off the origin: every coordinate
    carries rounding error along every normal (the offsets take each coordinate's magnitude
    along the normal)."""
    from pxr import Gf, Usd, UsdGeom

    path = write_stage(tmp_path / "tilt.usda", [_box("Box", 1.0, centre=(0.3, 0.0, 0.2)),
                                                _ground(1e5)])
    st = Usd.Stage.Open(path)
    world = UsdGeom.Xformable(st.GetPrimAtPath("/World"))
    world.AddRotateXYZOp().Set(Gf.Vec3f(23.0, 11.0, 37.0))
    world.AddTranslateOp().Set(Gf.Vec3d(0.37, -0.21, 0.13))
    st.GetRootLayer().Save()
    out = _bake(path)
    _assert_furnace(*out["Box"], "box on a tilted 1e5 ground")
    _assert_dark(out["Ground"][0], "tilted ground")


def test_the_numpy_reference_traces_the_same_paths_on_a_huge_ground(tmp_path):
    """Both tracers apply the same offsets (one implementation): path for path on a unit
    box over a ground 1e5 its size, points on every patch."""
    from support.stages import write_stage as _ws

    from usdrad import mesh
    from usdrad.methods import pathtrace
    from usdrad.trace import Engine
    from usdrad.trace.paths import element_streams, trace_paths_compiled, trace_paths_numpy
    from usdrad.usd.read import read_stage

    eng = Engine.build(read_stage(_ws(tmp_path / "g.usda", [_box("Box", 1.0), _ground(1e5)])))
    scene = eng.scene     # the tracing frame: scaled by 2^-17
    el = mesh.uniform(scene, 1)
    streams = element_streams(5, el.patch, el.code)
    _, x, normal, _, paths = pathtrace.sample_points(scene, el, streams, 64)
    args = (x.reshape(-1, 3), normal.reshape(-1, 3), np.repeat(el.patch, 64), paths.ravel())
    a = trace_paths_numpy(eng, *args)
    b = trace_paths_compiled(eng, *args)
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    box = scene.prim[np.repeat(el.patch, 64)] == 0
    assert abs(a[box, 0].mean() / EXACT - 1) < 0.05 and np.all(a[~box] == 0)
