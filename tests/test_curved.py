"""Curved patches through the numerics: the compiled sampler against numpy, the inverse
map, the Embree tessellation's stated distance from the surface, bit-identity across
threads."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import implicit_stage
from support.subdiv import cube_mesh

import usdrad
from usdrad import mesh
from usdrad.mesh.lookup import invert_patch_map
from usdrad.methods.pathtrace import sample_points
from usdrad.trace import Engine, element_streams
from usdrad.trace.tracer import CURVED_TOLERANCE, CURVED_VISIBILITY
from usdrad.usd.read import read_stage


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """A catmullClark cube with a capped cylinder inside it (the cube's inside is concave
    for the cylinder), and a sphere alone."""
    from pxr import Gf, Usd, UsdGeom

    d = tmp_path_factory.mktemp("curved")
    src = implicit_stage(d / "c.usda", "Cylinder", radius=0.3, height=0.8, translate=(0, 0, 0))
    stage = Usd.Stage.Open(src)
    m = UsdGeom.Mesh.Define(stage, "/World/box")
    me, pts = cube_mesh()
    m.CreatePointsAttr([Gf.Vec3f(*(2.0 * p)) for p in pts])
    m.CreateFaceVertexCountsAttr([4] * 6)
    faces = me.verts.reshape(6, 4)[:, ::-1]          # facing in: the cylinder is inside
    m.CreateFaceVertexIndicesAttr([int(k) for k in faces.ravel()])
    stage.GetRootLayer().Save()
    sphere = implicit_stage(d / "s.usda", "Sphere", radius=1.0)
    return {"box": read_stage(src), "sphere": read_stage(sphere), "paths": (src, sphere)}


@pytest.mark.parametrize("name", ["box", "sphere"])
def test_compiled_sampler_matches_numpy_on_curved_patches(scenes, name):
    scene = scenes[name]
    el = mesh.uniform(scene, 2)
    streams = element_streams(3, el.patch, el.code)
    a = sample_points(scene, el, streams, 8, compiled=True)
    b = sample_points(scene, el, streams, 8, compiled=False)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    assert np.all(a[3] > 0)                               # no degenerate point sampled


@pytest.mark.parametrize("name", ["box", "sphere"])
def test_inverse_map_of_curved_patches(scenes, name):
    scene = scenes[name]
    rng = np.random.default_rng(0)
    patch = rng.integers(0, scene.n_patches, 400)
    uv = rng.random((400, 2))
    tri = scene.kind[patch] == 3
    uv[tri & (uv.sum(1) > 1)] = 1 - uv[tri & (uv.sum(1) > 1)]
    x = mesh.surface_map(scene, patch, uv[:, None])[0][:, 0]
    got = invert_patch_map(scene, patch, x)
    back = mesh.surface_map(scene, patch, got[:, None])[0][:, 0]
    assert np.abs(back - x).max() < 1e-9 * scene.diagonal


@pytest.mark.parametrize("name", ["box", "sphere"])
def test_tessellation_stays_within_its_stated_distance(scenes, name):
    """Points on the exact surface lie at most a quarter of their patch's tolerance behind
    the triangles of their own patch and two tolerances from them."""
    scene = scenes[name]
    eng = Engine.build(scene)
    rng = np.random.default_rng(1)
    curved = np.flatnonzero(scene.curved_patches(np.arange(scene.n_patches)))
    worst_behind, worst = 0.0, 0.0
    for p in curved:
        tris = eng.tracer.triangles[eng.tracer.patch == p]
        assert scene.kind[p] == 4
        k = int(round(np.sqrt(len(tris) / 2)))      # a k x k grid, two triangles a cell
        uv = rng.random((300, 2))
        x = mesh.surface_map(scene, np.full(300, p), uv[:, None])[0][:, 0]
        # the triangle whose (u,v) cell holds the point: (a, b, c) then (a, c, d) per cell
        i, j = np.minimum((uv * k).astype(int), k - 1).T
        fu, fv = uv[:, 0] * k - i, uv[:, 1] * k - j
        t = np.where(fu >= fv, i * k + j, k * k + i * k + j)
        tri = tris[t]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n = n / np.linalg.norm(n, axis=1, keepdims=True) * scene.sign[p]
        h = np.einsum("ij,ij->i", x - tri[:, 0], n) / eng.tracer.tolerance[p]
        worst_behind = max(worst_behind, float(-h.min()))
        worst = max(worst, float(np.abs(h).max()))
    # the grid is chosen on probes (centroids, edge midpoints): allow their slack
    assert worst_behind <= 1.5 * CURVED_TOLERANCE
    assert worst <= 1.5 * CURVED_VISIBILITY


def test_curved_bakes_are_bit_identical_whatever_the_threads(scenes):
    src, _ = scenes["paths"]
    a = usdrad.bake(src, write=False, level=2, samples=16, threads=1, progress=False)
    b = usdrad.bake(src, write=False, level=2, samples=16, threads=2, progress=False)
    assert np.array_equal(a.field.values, b.field.values)
    assert np.array_equal(a.field.stderr, b.field.stderr)


def _instanced_pyramids(path, n):
    """``n`` instances of one crease pyramid (catmullClark, semi-sharp creases, triangles)
    under a PointInstancer, spread and turned, on a ground quad under a dome."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    s = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(s, "Z")
    g = UsdGeom.Mesh.Define(s, "/World/ground")
    g.CreatePointsAttr([(-4, -4, 0), (4 * n, -4, 0), (4 * n, 4, 0), (-4, 4, 0)])
    g.CreateFaceVertexCountsAttr([4])
    g.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    g.CreateSubdivisionSchemeAttr("none")
    pi = UsdGeom.PointInstancer.Define(s, "/World/PI")
    proto = UsdGeom.Mesh.Define(s, "/World/PI/Protos/Pyramid")
    proto.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), (0, 0, 1.5)])
    proto.CreateFaceVertexCountsAttr([4, 3, 3, 3, 3])
    proto.CreateFaceVertexIndicesAttr([0, 3, 2, 1, 0, 1, 4, 1, 2, 4, 2, 3, 4, 3, 0, 4])
    proto.CreateCreaseIndicesAttr([0, 1, 2, 3, 0, 0, 4, 1, 4, 2, 4, 3, 4])
    proto.CreateCreaseLengthsAttr([5, 2, 2, 2, 2])
    proto.CreateCreaseSharpnessesAttr([2.5, 1.25, 1.25, 1.25, 1.25])
    pi.CreatePrototypesRel().SetTargets([proto.GetPath()])
    pi.CreateProtoIndicesAttr([0] * n)
    pi.CreatePositionsAttr([Gf.Vec3f(4.0 * k, 0, 0) for k in range(n)])
    pi.CreateOrientationsAttr([Gf.Quath(float(np.cos(0.2 * k)), 0, 0, float(np.sin(0.2 * k)))
                               for k in range(n)])
    UsdLux.DomeLight.Define(s, "/World/sky")
    s.GetRootLayer().Save()
    return str(path)


def test_instances_share_their_local_leaves_and_bake_as_unshared_ones(tmp_path, monkeypatch):
    """The instances of a prototype keep one copy of its local leaf control points (an
    index per leaf besides): the copy does not grow with the instance count, and a bake
    reads them exactly as unshared copies."""
    from usdrad.usd import subdivision

    few = read_stage(_instanced_pyramids(tmp_path / "two.usda", 2), expand_instancers=True)
    many = read_stage(_instanced_pyramids(tmp_path / "six.usda", 6), expand_instancers=True)
    per = few.curved.ctrl.shape[0] // 2
    assert many.curved.ctrl.shape[0] == 6 * per                # world leaves: per instance
    assert few.curved.ctrl_local.data.shape[0] == per          # local leaves: one copy
    assert many.curved.ctrl_local.data.shape[0] == per
    assert many.curved.ctrl_local.shape == many.curved.ctrl.shape
    src = str(tmp_path / "six.usda")
    kw = dict(write=False, level=1, samples=8, progress=False, expand_instancers=True)
    shared = usdrad.bake(src, **kw)
    monkeypatch.setattr(subdivision, "_local_points",
                        lambda b, tree, pts: tree.control_points(pts))   # a copy each
    alone = read_stage(src, expand_instancers=True)
    assert alone.curved.ctrl_local.data.shape[0] == 6 * per
    np.testing.assert_array_equal(np.asarray(alone.curved.ctrl_local),
                                  np.asarray(many.curved.ctrl_local))
    unshared = usdrad.bake(src, **kw)
    np.testing.assert_allclose(shared.field.values, unshared.field.values, rtol=0, atol=1e-12)
    # the local (written) points of every instance's patches agree
    patch = np.flatnonzero(many.curved_patches(np.arange(many.n_patches)))
    uv = np.random.default_rng(3).random((patch.size, 2))
    for a, b in zip(mesh.curved_map(many, patch, uv, local=True),
                    mesh.curved_map(alone, patch, uv, local=True)):
        np.testing.assert_array_equal(a, b)
