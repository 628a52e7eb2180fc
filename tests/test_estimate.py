"""Monte Carlo estimates against exact answers: white furnace, Lambert's formula, UsdLux lights.

Each bake uses a fixed seed; comparisons are z-tests against the estimator's own standard
error (constant basis: the element mean and its sample standard error).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from support.analytic import lambert_irradiance
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import mesh

Z = 4.0


def element_reference(result, f, order=6):
    """Exact element means of ``f(x, n)`` by Gauss quadrature over each element: (E,)."""
    s, el = result.scene, result.elements
    qp, qw, tp, tw = mesh.quadrature(order)
    tri = s.kind[el.patch] == 3
    st = np.where(tri[:, None, None], tp[None], qp[None])
    w = np.where(tri[:, None], tw[None], qw[None])
    pts = mesh.evaluate(s, el, st)
    vals = f(pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3)).reshape(pts.jac.shape)
    return (vals * pts.jac * w).sum(1) / (pts.jac * w).sum(1)


def rows_of(result, path):
    p = [i.path for i in result.scene.prims].index(path)
    return np.flatnonzero(result.scene.prim[result.elements.patch] == p)


def assert_z(est, err, ref, z=Z):
    zs = (est - ref) / err
    assert np.all(np.isfinite(zs))
    assert np.max(np.abs(zs)) < z, f"max |z| = {np.max(np.abs(zs)):.2f}"
    # no common bias either: the mean difference against its own standard error
    assert abs(np.sum(est - ref)) < z * np.sqrt(np.sum(err**2))


def test_white_furnace_every_element():
    # 24 elements x 32768 samples: the mean's standard error (~0.09 %) is under a quarter of the
    # 0.5 % the mean must meet, so the bound is a real check, not luck
    r = usdrad.bake(f"{STAGES}/furnace.usda", write=False, level=1, samples=32768, seed=1,
                    progress=False)
    v, e = r.field.values[:, 0], r.field.stderr[:, 0]
    exact = 1.0 / (1 - 0.75)
    se_mean = np.sqrt(np.sum(e**2)) / v.size
    assert 4 * se_mean < 0.005 * exact
    assert abs(v.mean() / exact - 1) < 0.005
    assert_z(v, e, exact)


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("bounces", [1, 2, 5])
def test_furnace_truncated_paths_lose_the_predicted_energy(bounces, exact):
    from usdrad.sampling import combine
    from usdrad.trace import Engine, trace_paths
    from usdrad.trace.polygon import EXACT_DEPTH
    from usdrad.usd import read as usdread

    s = usdread.read_stage(f"{STAGES}/furnace.usda")
    eng = Engine.build(s, exact=exact)
    n = 40000
    rng = np.random.default_rng(3)
    x = np.c_[rng.random((n, 2)), np.zeros(n)]
    b = trace_paths(eng, x, np.tile([0, 0, 1.0], (n, 1)), np.zeros(n, np.int64),
                    combine(np.arange(n, dtype=np.uint64), 99), max_bounces=bounces)[:, 0]
    rho = 0.75
    truth = (1 - rho ** (bounces + 1)) / (1 - rho)
    if not exact or bounces > EXACT_DEPTH:
        # (deeper vertices sample the walls by area, shared with bounce hits)
        assert abs(b.mean() - truth) < Z * b.std() / math.sqrt(n)
        return
    # every emitter is in full view and no path meets roulette this early: each of the
    # first vertices' next-event samples weighs the walls' exact unoccluded light
    # (lights.Emitters._exact), and the paths end there
    assert b.std() < 1e-6 * truth
    # the paths start a ray offset above the floor, which hides the walls' bands below it:
    # about 4e-8 of the light, which the estimate no longer buries in noise
    assert abs(b.mean() - truth) < 1e-7 * truth


def _emitter_over_floor(tmp_path, light):
    """A 1 x 1 floor (albedo 0.5) under a 0.4 x 0.4 emitter 0.5 above it, nothing else."""
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5))]
    lights = []
    if light == "mesh":
        meshes.append(dict(name="lamp", faces=[square(0.1, 0.5, 0.05, 0.4, flip=True)],
                           albedo=(0, 0, 0), emission=(2.0, 2.0, 2.0)))
    else:
        lights.append(light)
    return write_stage(tmp_path / "lamp.usda", meshes, lights)


def test_direct_light_from_emissive_quad_matches_lambert(tmp_path):
    path = _emitter_over_floor(tmp_path, "mesh")
    r = usdrad.bake(path, write=False, level=2, samples=256, seed=2, progress=False)
    rows = rows_of(r, "/World/floor")
    poly = np.array(square(0.1, 0.5, 0.05, 0.4, flip=True), float)
    ref = element_reference(r, lambda x, n: 0.5 * lambert_irradiance(x, n, poly, 2.0))
    assert_z(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def test_receiver_touching_emitter_has_honest_error(tmp_path):
    """A wall standing on an emitting floor: irradiance is log-singular at the shared edge,
    where light sampling alone has unbounded variance; MIS keeps the z-test honest."""
    floor = square(0, 0, 0, 1.0)
    wall = [(-0.5, 0, -0.5), (0.5, 0, -0.5), (0.5, 1, -0.5), (-0.5, 1, -0.5)]
    path = write_stage(tmp_path / "edge.usda", [
        dict(name="floor", faces=[floor], albedo=(0, 0, 0), emission=(1, 1, 1)),
        dict(name="wall", faces=[wall], albedo=(0.6, 0.6, 0.6))])
    r = usdrad.bake(path, write=False, level=2, samples=256, seed=5, progress=False)
    rows = rows_of(r, "/World/wall")
    ref = element_reference(r, lambda x, n: 0.6 * lambert_irradiance(x, n, np.array(floor, float),
                                                                    1.0), order=12)
    assert_z(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def _rect(stage):
    from pxr import Gf, UsdGeom, UsdLux

    lt = UsdLux.RectLight.Define(stage, "/World/rect")
    lt.CreateWidthAttr(0.4)
    lt.CreateHeightAttr(0.4)
    lt.CreateIntensityAttr(4.0)
    lt.CreateExposureAttr(-1.0)
    lt.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    x = UsdGeom.Xformable(lt)
    x.AddTranslateOp().Set(Gf.Vec3d(0.1, 0.5, 0.05))
    x.AddRotateXOp().Set(-90.0)


def test_rect_light_matches_lambert(tmp_path):
    r = usdrad.bake(_emitter_over_floor(tmp_path, _rect), write=False, level=2, samples=256,
                    seed=3, progress=False)
    rows = rows_of(r, "/World/floor")
    poly = np.array(square(0.1, 0.5, 0.05, 0.4), float)
    for ch, col in enumerate((1.0, 0.5, 0.25)):
        ref = element_reference(r, lambda x, n, c=col: 0.5 * lambert_irradiance(x, n, poly, 2.0 * c))
        assert_z(r.field.values[rows, ch], r.field.stderr[rows, ch], ref[rows])


def test_disk_light_matches_lambert(tmp_path):
    from pxr import Gf, UsdGeom, UsdLux

    def disk(stage):
        lt = UsdLux.DiskLight.Define(stage, "/World/disk")
        lt.CreateRadiusAttr(0.2)
        lt.CreateIntensityAttr(3.0)
        lt.CreateNormalizeAttr(True)
        x = UsdGeom.Xformable(lt)
        x.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.4, 0.0))
        x.AddRotateXOp().Set(-90.0)

    r = usdrad.bake(_emitter_over_floor(tmp_path, disk), write=False, level=1, samples=256,
                    seed=4, progress=False)
    rows = rows_of(r, "/World/floor")
    k = 256  # area-matched polygon stands in for the disk in Lambert's formula
    rad = 0.2 * math.sqrt(2 * math.pi / (k * math.sin(2 * math.pi / k)))
    ang = -np.arange(k) * 2 * math.pi / k
    poly = np.stack([rad * np.cos(ang), np.full(k, 0.4), rad * np.sin(ang)], 1)
    radiance = 3.0 / (math.pi * 0.2**2)  # normalize: divided by the area (m, authored)
    ref = element_reference(r, lambda x, n: 0.5 * lambert_irradiance(x, n, poly, radiance), order=4)
    assert_z(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def test_sphere_light_irradiance(tmp_path):
    from pxr import Gf, UsdGeom, UsdLux

    def sphere(stage):
        lt = UsdLux.SphereLight.Define(stage, "/World/ball")
        lt.CreateRadiusAttr(0.1)
        lt.CreateIntensityAttr(5.0)
        UsdGeom.Xformable(lt).AddTranslateOp().Set(Gf.Vec3d(0.2, 0.3, 0.0))

    r = usdrad.bake(_emitter_over_floor(tmp_path, sphere), write=False, level=2, samples=64,
                    seed=6, progress=False)
    rows = rows_of(r, "/World/floor")
    c = np.array([0.2, 0.3, 0.0])

    def irr(x, n):  # a sphere wholly above the horizon acts like a point: pi L (R/d)^2 cos
        d = c - x
        dist = np.linalg.norm(d, axis=1)
        return math.pi * 5.0 * (0.1 / dist) ** 2 * np.einsum("ij,ij->i", d / dist[:, None], n)

    ref = element_reference(r, lambda x, n: 0.5 * irr(x, n))
    assert_z(r.field.values[rows, 0], r.field.stderr[rows, 0], ref[rows])


def test_rect_light_and_emissive_quad_light_the_cornell_box_alike():
    """The same lamp as an emissive quad (MIS with bounces) and as a UsdLux RectLight
    (next-event estimation only): every wall's mean radiosity agrees within the errors."""
    kw = dict(write=False, level=1, samples=1024, progress=False)
    a = usdrad.bake(f"{STAGES}/cornell_box.usda", seed=1, **kw)
    b = usdrad.bake(f"{STAGES}/cornell_box_rectlight.usda", seed=2, **kw)
    for name in ("floor", "back_wall", "left_wall", "right_wall", "short_block", "tall_block"):
        ra, rb = rows_of(a, f"/World/Geom/{name}"), rows_of(b, f"/World/Geom/{name}")
        ma, mb = a.field.values[ra].mean(0), b.field.values[rb].mean(0)
        sa = np.sqrt((a.field.stderr[ra] ** 2).sum(0)) / ra.size
        sb = np.sqrt((b.field.stderr[rb] ** 2).sum(0)) / rb.size
        assert np.all(np.abs(ma - mb) < Z * np.sqrt(sa**2 + sb**2)), name


def test_distant_light_irradiance_on_a_tilted_sun(tmp_path):
    from pxr import UsdGeom, UsdLux

    def sun(stage):
        lt = UsdLux.DistantLight.Define(stage, "/World/sun")
        lt.CreateAngleAttr(10.0)
        lt.CreateIntensityAttr(3.0)
        lt.CreateNormalizeAttr(True)
        x = UsdGeom.Xformable(lt)
        x.AddRotateXOp().Set(-60.0)  # local -Z tilted 30 degrees off straight down

    r = usdrad.bake(_emitter_over_floor(tmp_path, sun), write=False, level=1, samples=64,
                    seed=7, progress=False)
    rows = rows_of(r, "/World/floor")
    half = math.radians(5.0)
    radiance = 3.0 / (2 * math.pi * (1 - math.cos(half)))  # normalize: per solid angle
    exact = 0.5 * radiance * math.pi * math.sin(half) ** 2 * math.cos(math.radians(30.0))
    assert_z(r.field.values[rows, 0], r.field.stderr[rows, 0], np.full(rows.size, exact))


def test_dome_light_on_an_open_floor(tmp_path):
    from pxr import Gf, UsdLux

    def dome(stage):
        lt = UsdLux.DomeLight.Define(stage, "/World/sky")
        lt.CreateIntensityAttr(2.0)
        lt.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))

    r = usdrad.bake(_emitter_over_floor(tmp_path, dome), write=False, level=1, samples=64,
                    seed=8, progress=False)
    rows = rows_of(r, "/World/floor")
    # nothing above the floor: it sees the sky over its whole hemisphere, B = rho pi L
    exact = 0.5 * math.pi * 2.0 * np.array([1, .5, .25])
    np.testing.assert_allclose(r.field.values[rows], np.tile(exact, (rows.size, 1)), rtol=1e-12)


@pytest.mark.parametrize("name", ["cornell_box", "instanced", "furnace"])
def test_embree_gets_shared_vertices_and_the_same_triangles(name):
    """Welded Embree buffers give back every triangle bit for bit, in order (primID is the
    triangle index), with fewer vertices than three per triangle; a source point placed at
    two different positions (no longer one vertex) falls back to one vertex per corner."""
    from usdrad.trace import tracer as trace
    from usdrad.usd.read import read_stage

    scene = read_stage(os.path.join(STAGES, f"{name}.usda"))
    tr = trace.Tracer(scene)
    verts, idx = tr.buffers
    assert verts.dtype == np.float32 and idx.dtype == np.int32
    np.testing.assert_array_equal(verts[idx], tr.triangles.astype(np.float32))
    assert verts.shape[0] < 3 * tr.triangles.shape[0]
    _, _, ids, _ = trace._tessellation(scene, tr.tolerance)
    moved = tr.triangles.copy()
    row = int(np.flatnonzero(np.all(ids >= 0, axis=1))[0])
    moved[row, 0] += 1.0   # its point's other uses stay where they were
    v2, i2 = trace.embree_buffers(moved, ids)
    assert v2.shape[0] == 3 * moved.shape[0]
    np.testing.assert_array_equal(v2[i2], moved.astype(np.float32))
