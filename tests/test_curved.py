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
