"""Bases beyond the core: legendre:K (squares and triangles), haar, --clamp, output layout."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.scenes import patch_scene
from support.stages import STAGES

import usdrad
from usdrad import bases, mesh
from usdrad.bases import batches, haar, legendre
from usdrad.errors import UsdradError
from usdrad.scene import QUAD, TRI

HOWELL = os.path.join(STAGES, "howell_box.usda")
SHADOW = os.path.join(STAGES, "shadow_edge.usda")
INSTANCED = os.path.join(STAGES, "instanced.usda")


PARALLELOGRAM = [(0, 0, 0), (2, 0, 0), (2.5, 1, 0), (0.5, 1, 0)]
TRAPEZOID = [(0, 0, 0), (2, 0, 0), (1.5, 1, 0), (0.5, 1, 0)]   # planar, |J| varies
TRIANGLE = [(0, 0, 1), (1, 0.2, 1), (0.3, 1, 1.5)]


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_legendre_functions_are_orthonormal_on_both_domains(k):
    qp, qw, tp, tw = mesh.quadrature(k + 2)
    for vals, w, area in ((legendre.quad_values(qp, k), qw, 1.0),
                          (legendre.triangle_values(tp, k), tw, 0.5)):
        g = (vals * w[:, None]).T @ vals / area
        np.testing.assert_allclose(g, np.eye(legendre.n_functions(k)), atol=1e-12)
        np.testing.assert_allclose(vals[:, 0], 1.0)


def test_square_gram_schmidt_gives_tensor_legendre():
    """The triangle's construction (monomials orthonormalised in coefficient order) applied
    to the square reproduces p_i(s) p_j(t): one convention for both domains."""
    k = 3
    qp, qw, _, _ = mesh.quadrature(k + 2)
    mono = np.stack([qp[:, 0] ** i * qp[:, 1] ** j for i, j in legendre.exponents(k)], 1)
    low = np.linalg.cholesky((mono * qw[:, None]).T @ mono)
    np.testing.assert_allclose(mono @ np.linalg.inv(low).T, legendre.quad_values(qp, k),
                               atol=1e-10)


def test_affine_gram_is_area_times_identity_and_trapezoid_is_not():
    scene = patch_scene([(QUAD, PARALLELOGRAM), (QUAD, TRAPEZOID), (TRI, TRIANGLE)])
    el = mesh.uniform(scene, 0)
    g, affine = legendre.element_gram(scene, el, 2)
    area = mesh.areas(scene, el)
    assert list(affine) == [True, False, True]
    for i in (0, 2):
        np.testing.assert_allclose(g[i], area[i] * np.eye(6), atol=1e-12)
    assert np.max(np.abs(g[1] - np.diag(np.diag(g[1])))) > 0.01 * area[1]


@pytest.mark.parametrize("k", [1, 2, 3])
def test_projection_reproduces_polynomials_on_any_element(k):
    scene = patch_scene([(QUAD, PARALLELOGRAM), (QUAD, TRAPEZOID), (TRI, TRIANGLE)])
    el = mesh.uniform(scene, 1)
    vt = mesh.vertices(scene, el)
    # one batch: the exact quadrature below is exact only as a whole, not in batches
    proj = legendre.LegendreProjector(scene, el, vt, k, batches=1)
    qp, qw, tp, tw = mesh.quadrature(8)                  # 64 points, exact for these degrees
    tri = scene.kind[el.patch] == TRI
    st = np.where(tri[:, None, None], tp[None], qp[None])
    w = np.where(tri[:, None], tw[None], qw[None]) * mesh.evaluate(scene, el, st).jac

    def f(s, t):   # a polynomial of total degree k in the element's reference coordinates
        return 0.7 + 0.3 * s**k - 0.4 * t + 0.25 * s * t ** (k - 1)

    vals = np.repeat(f(st[..., 0], st[..., 1])[..., None], 3, axis=-1)
    proj.add(np.arange(len(el)), st, w, vals)
    fld = proj.finish()
    rows, cst = legendre.corner_reference(scene, el, vt)
    np.testing.assert_allclose(fld.values[:, 0], f(cst[:, 0], cst[:, 1]), atol=1e-9)
    np.testing.assert_allclose(fld.evaluate(scene, el, vt, rows, cst)[:, 0],
                               f(cst[:, 0], cst[:, 1]), atol=1e-9)


def test_zero_area_element_is_refused_naming_the_patch():
    scene = patch_scene([(QUAD, PARALLELOGRAM), (QUAD, [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)])])
    el = mesh.uniform(scene, 0)
    with pytest.raises(UsdradError, match="patch 1") as exc:
        legendre.LegendreProjector(scene, el, mesh.vertices(scene, el), 1)
    assert "/World/p1" in str(exc.value)


def test_legendre0_bake_equals_constant_bake():
    c = usdrad.bake(SHADOW, write=False, level=2, samples=16)
    leg = usdrad.bake(SHADOW, write=False, basis="legendre:0", level=2, samples=16)
    np.testing.assert_allclose(leg.field.coeffs[:, 0], c.field.values, rtol=1e-10, atol=1e-12)
    rows = np.repeat(np.arange(len(leg.elements)), leg.vertices.face_counts)
    np.testing.assert_allclose(leg.field.values, c.field.values[rows], rtol=1e-10, atol=1e-12)


def test_parse_names():
    assert bases.parse("legendre:3") == bases.LegendreBasis("legendre:3", 3)
    assert bases.parse("legendre:3").per_element == 10
    assert bases.parse("haar") == bases.HaarBasis("haar", 0.0)
    assert bases.parse("haar:0.05").threshold == 0.05
    assert bases.parse("haar:0.05").coarse is bases.CONSTANT
    assert bases.parse("constant") == bases.CONSTANT
    nodal = bases.parse("bilinear-nodal")
    assert nodal.nodal and nodal.interpolation == "vertex" and not nodal.elementwise
    assert [k for k, b in bases.KINDS.items() if b.elementwise] == ["constant", "haar"]
    for bad in ("legendre", "legendre:4", "legendre:1.5", "haar:1", "haar:x", "spline",
                "constant:1", "bilinear-nodal:2"):
        with pytest.raises(UsdradError):
            bases.parse(bad)


# ----------------------------------------------------------------- haar

def _mixed_tree():
    scene = patch_scene([(QUAD, PARALLELOGRAM), (TRI, TRIANGLE)])
    el = mesh.uniform(scene, 2)
    el = mesh.refine(scene, el, (el.code % 3) == 0)
    rng = np.random.default_rng(4)
    vals = rng.random((len(el), 3)) * 5
    return scene, el, mesh.areas(scene, el), vals


def test_haar_pull_push_and_levels():
    scene, el, area, vals = _mixed_tree()
    tree = haar.HaarTree.pull(el, area, vals, np.full_like(vals, 0.1))
    np.testing.assert_allclose(tree.push(), vals, atol=1e-12)           # lossless
    for lev in range(int(el.level.max()) + 1):
        got = tree.at_level(lev)
        for i in range(len(el)):
            if el.level[i] <= lev:         # shallower leaves read as themselves
                np.testing.assert_allclose(got[i], vals[i], rtol=1e-12)
                continue
            anc = el.code[i] >> (2 * (int(el.level[i]) - lev))
            same = (el.patch == el.patch[i]) & (el.level >= lev) & \
                ((el.code >> (2 * np.maximum(el.level - lev, 0))) == anc)
            want = np.sum(area[same, None] * vals[same], 0) / area[same].sum()
            np.testing.assert_allclose(got[i], want, rtol=1e-12)
    # triangle children have equal areas, so their parent is their plain mean
    tri_roots = tree.parent < 0
    assert tri_roots.sum() == 2


def test_haar_compression_keeps_every_average_and_drops_detail():
    scene, el, area, vals = _mixed_tree()
    tree = haar.HaarTree.pull(el, area, vals, np.zeros_like(vals))
    counts = []
    for thr in (0.0, 0.5, 1.0, 2.0, 100.0):
        keep = tree.compress(thr) if thr > 0 else None
        leaf = tree.push(keep)
        counts.append(tree.coefficient_count(keep))
        for p in range(2):   # the patch average (energy) is unchanged
            on = el.patch == p
            np.testing.assert_allclose(np.sum(area[on, None] * leaf[on], 0),
                                       np.sum(area[on, None] * vals[on], 0), rtol=1e-12)
    assert counts == sorted(counts, reverse=True) and counts[-1] == 2 and counts[0] > counts[1]


def test_haar_reads_a_coarser_bake_from_a_finer_one():
    fine = usdrad.bake(HOWELL, write=False, basis="haar", level=2, samples=64)
    coarse = usdrad.bake(HOWELL, write=False, level=1, samples=256)
    read = fine.field.tree.at_level(1)
    err = fine.field.tree.stderr_at_level(1)
    # every level-2 leaf reads its level-1 ancestor; compare with the level-1 bake
    code1 = fine.elements.code >> 2
    for i in range(len(coarse.elements)):
        on = (fine.elements.patch == coarse.elements.patch[i]) & \
            (code1 == coarse.elements.code[i])
        assert np.all(np.abs(read[on] - coarse.field.values[i])
                      < 4 * np.hypot(err[on], coarse.field.stderr[i]))


def test_haar_threshold_reduces_stored_coefficients():
    a = usdrad.bake(SHADOW, write=False, basis="haar", level=4, samples=16)
    b = usdrad.bake(SHADOW, write=False, basis="haar:0.02", level=4, samples=16)
    assert b.field.kept_coefficients < 0.5 * a.field.kept_coefficients
    area = mesh.areas(a.scene, a.elements)
    for p in range(a.scene.n_patches):
        on = a.elements.patch == p
        np.testing.assert_allclose(np.sum(area[on, None] * b.field.values[on], 0),
                                   np.sum(area[on, None] * a.field.values[on], 0), rtol=1e-9)


# ----------------------------------------------------------------- output and clamp

def _primvars(out, src, path):
    from pxr import Sdf, Usd, UsdGeom

    root = Sdf.Layer.CreateAnonymous("c.usda")
    root.subLayerPaths = [out, src]
    stage = Usd.Stage.Open(root)
    prim = stage.GetPrimAtPath(path)
    m = UsdGeom.Mesh(prim)
    api = UsdGeom.PrimvarsAPI(prim)
    return stage, m, api


def test_legendre_writes_facevarying_corners_and_all_coefficients(tmp_path):
    out = str(tmp_path / "leg.usda")
    r = usdrad.bake(HOWELL, out, basis="legendre:2", level=1, samples=32)
    stage, m, api = _primvars(out, HOWELL, "/World/Geom/floor")
    rad = api.GetPrimvar("radiosity")
    assert rad.GetInterpolation() == "faceVarying"
    assert len(rad.Get()) == len(m.GetFaceVertexIndicesAttr().Get())
    co = api.GetPrimvar("radiosity:coeffs")
    assert co.GetInterpolation() == "uniform" and co.GetElementSize() == 18
    coeffs = np.array(co.Get(), float).reshape(-1, 6, 3)
    assert coeffs.shape[0] == len(m.GetFaceVertexCountsAttr().Get())
    # the corner values follow from the coefficients at the corners' (s, t)
    on = np.flatnonzero(r.elements.patch == 2)
    np.testing.assert_allclose(coeffs, r.field.coeffs[on], rtol=1e-5, atol=1e-6)
    corners = legendre.quad_values(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), 2)
    np.testing.assert_allclose(np.array(rad.Get(), float).reshape(-1, 4, 3),
                               np.einsum("ka,eac->ekc", corners, coeffs), rtol=1e-4, atol=1e-5)


def test_haar_writes_every_level(tmp_path):
    out = str(tmp_path / "haar.usda")
    r = usdrad.bake(HOWELL, out, basis="haar", level=2, samples=16)
    stage, m, api = _primvars(out, HOWELL, "/World/Geom/wall_x0")
    co = np.array(api.GetPrimvar("radiosity:coeffs").Get(), float).reshape(-1, 3, 3)
    rad = np.array(api.GetPrimvar("radiosity").Get(), float)
    assert co.shape[0] == 16
    np.testing.assert_allclose(co[:, 2], rad, rtol=1e-6)                # depth 2 = leaves
    np.testing.assert_allclose(co[:, 0], np.broadcast_to(co[0, 0], (16, 3)), rtol=1e-6)  # one root
    on = r.elements.patch == 0
    area = mesh.areas(r.scene, r.elements)[on]
    np.testing.assert_allclose(co[0, 0], area @ r.field.values[on] / area.sum(), rtol=1e-5)


def test_triangle_patches_get_legendre_and_haar(tmp_path):
    for b in ("legendre:2", "haar"):
        r = usdrad.bake(INSTANCED, str(tmp_path / "t.usda"), basis=b, level=1, samples=24)
        tri = r.scene.kind[r.elements.patch] == TRI
        assert tri.sum() > 0
        vals = r.field.coeffs[tri] if b.startswith("legendre") else r.field.values[tri]
        assert np.all(np.isfinite(vals)) and np.any(np.abs(vals) > 0)


def test_clamp_makes_every_evaluation_non_negative():
    r = usdrad.bake(SHADOW, write=False, basis="legendre:3", level=3, samples=64)
    assert np.any(r.field.values < 0)           # Gibbs: the projection rings below zero
    c = r.field.clamped()
    assert np.all(c.values >= 0)
    np.testing.assert_array_equal(c.coeffs, r.field.coeffs)   # nothing lost
    rng = np.random.default_rng(0)
    rows = rng.integers(0, len(r.elements), 5000)
    st = rng.random((5000, 2))
    assert np.all(c.evaluate(r.scene, r.elements, r.vertices, rows, st) >= 0)
    assert np.any(r.field.evaluate(r.scene, r.elements, r.vertices, rows, st) < 0)
    b = usdrad.bake(SHADOW, write=False, basis="bilinear", level=3, samples=64, clamp=True)
    assert np.all(b.field.values >= 0) and b.provenance["clamp"]


@pytest.mark.parametrize("n", [64, 128, 2048, 24, 50, 7, 3])
def test_sample_layout_and_batches_cover_the_element(n):
    """Every count gets a jittered grid with one sample per cell (square or up to 2:1), or
    Latin strata; every batch of :func:`bases.batch_index` spreads over the whole element
    (a batch confined to a few columns biased the matched weights' higher coefficients)."""
    from usdrad.sampling import grid_shape, stratified_square

    st = stratified_square(np.arange(3, dtype=np.uint64), n)
    c, r = grid_shape(n)
    if c:
        assert c * r == n and r <= c <= 2 * r
        cells = np.floor(st[..., 0] * c).astype(int) * r + np.floor(st[..., 1] * r).astype(int)
    else:
        assert n in (3, 7)
        cells = np.floor(st[..., 0] * n).astype(int) * n + np.floor(st[..., 1] * n).astype(int)
        assert all(np.unique(np.floor(st[k, :, a] * n)).size == n for k in range(3) for a in (0, 1))
    assert all(np.unique(cells[k]).size == n for k in range(3))   # one sample per stratum
    b = batches.batch_index(n, 8)
    per = np.bincount(b, minlength=8)
    assert per.max() - per.min() <= 1 and (per.min() >= 1 or n < 8)
    s, t = st[0, :, 0], st[0, :, 1]
    for k in range(8):
        mine = b == k
        # each batch reaches across the element both ways
        if mine.sum() >= 4:
            assert s[mine].max() - s[mine].min() > 0.5 and t[mine].max() - t[mine].min() > 0.5
        if c and mine.sum() >= r:
            assert np.unique(np.floor(t[mine] * r)).size == r   # every row
            assert np.unique(np.floor(s[mine] * c)).size >= r   # columns across the width
