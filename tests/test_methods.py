"""Methods beyond path tracing: hit lookup, final gather, classic (Galerkin) radiosity."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.analytic import box_form_factors, box_solution, parallel_rectangles, perpendicular_rectangles
from support.scenes import patch_scene
from support.stages import STAGES

import usdrad
from usdrad import mesh
from usdrad.bases.transfer import element_means
from usdrad.cli import main as cli_main
from usdrad.color import LUMA
from usdrad.errors import UsdradError
from usdrad.mesh.lookup import HitLookup, LeafLookup, invert_patch_map
from usdrad.methods import galerkin
from usdrad.scene import QUAD, TRI
from usdrad.trace import Engine
from usdrad.usd import read as usdread

HOWELL = os.path.join(STAGES, "howell_box.usda")
FURNACE = os.path.join(STAGES, "furnace.usda")
CORNELL = os.path.join(STAGES, "cornell_box.usda")


def test_hit_lookup_inverts_patch_map_and_finds_the_leaf():
    scene = patch_scene([
        (QUAD, [(0, 0, 0), (2, 0, 0), (2.5, 1.5, 0.8), (-0.3, 1, 0)]),   # non-planar quad
        (QUAD, [(0, 0, 3), (1, 0, 3), (1, 1, 3), (0, 1, 3)]),
        (TRI, [(5, 0, 0), (6, 0.2, 0), (5.3, 1, 0.4)]),
    ])
    el = mesh.uniform(scene, 2)
    cen = mesh.centroids(scene, el).x[:, 0]
    el = mesh.refine(scene, el, cen[:, 0] < 0.9)                          # mixed depths
    el = mesh.refine(scene, el, (el.level == 3) & (el.code % 4 == 1))
    rng = np.random.default_rng(1)
    rows = rng.integers(0, len(el), 3000)
    st = rng.random((3000, 2))
    tri = scene.kind[el.patch[rows]] == TRI
    st[tri] = np.where((st[tri].sum(1) > 1)[:, None], 1 - st[tri], st[tri])
    sub = el.take(rows)
    x = mesh.evaluate(scene, sub, st[:, None, :]).x[:, 0]
    uv = invert_patch_map(scene, sub.patch, x)
    np.testing.assert_allclose(uv, mesh.element_uv(sub, st[:, None, :])[:, 0], atol=1e-9)
    got, got_st = LeafLookup(scene, el).locate(sub.patch, uv)
    assert np.all(got == rows)
    np.testing.assert_allclose(got_st, st, atol=1e-7)
    # through the tracer's triangle -> patch map as well
    eng = Engine.build(scene)
    tri_of_patch = np.array([np.flatnonzero(eng.tracer.patch == p)[0] for p in range(3)])
    r2, _ = HitLookup(scene, el, eng.tracer.patch)(tri_of_patch[sub.patch], x)
    eng.close()
    assert np.all(r2 == rows)


def test_howell_closed_forms():
    assert parallel_rectangles(1, 1, 1) == pytest.approx(0.199825, abs=1e-6)
    assert perpendicular_rectangles(1, 1, 1) == pytest.approx(0.200044, abs=1e-6)
    for dims in [(1, 1, 1), (1.0, 2.0, 0.5), (3.0, 0.7, 1.3)]:
        f = box_form_factors(*dims)
        np.testing.assert_allclose(f.sum(axis=1), 1.0, atol=1e-12)   # closure
        a = np.repeat([dims[1] * dims[2], dims[0] * dims[2], dims[0] * dims[1]], 2)
        np.testing.assert_allclose(a[:, None] * f, (a[:, None] * f).T, atol=1e-12)  # reciprocity


def test_form_factors_by_cosine_rays_match_howell():
    scene = usdread.read_stage(HOWELL)
    eng = Engine.build(scene)
    f, err = galerkin.form_factors(eng, mesh.uniform(scene, 0), 20000)
    eng.close()
    exact = box_form_factors(1, 1, 1)   # patches are -x, +x, -y, +y, -z, +z
    f, err = f.toarray(), err.toarray()
    assert np.all(np.diag(f) == 0)
    off = ~np.eye(6, dtype=bool)
    assert np.all(np.abs(f - exact)[off] < 4 * err[off])


def test_galerkin_one_element_per_face_is_the_exact_box_solution():
    scene = usdread.read_stage(HOWELL)
    exact = box_solution(box_form_factors(1, 1, 1), scene.albedo,
                                  scene.emission)
    r = usdrad.bake(HOWELL, write=False, method="galerkin", level=0, samples=4096)
    assert r.provenance["residual"] <= 1e-6 and r.provenance["iterations"] > 1
    assert r.provenance["solver"] == "gauss-seidel"
    assert np.all(np.abs(r.field.values - exact) < 4 * r.field.stderr)
    assert np.all(r.field.stderr < 0.03 * exact)
    jac = usdrad.bake(HOWELL, write=False, method="galerkin", level=0, samples=4096,
                      solver="jacobi")
    assert jac.provenance["solver"] == "jacobi"
    np.testing.assert_allclose(jac.field.values, r.field.values, rtol=1e-5)
    assert jac.provenance["iterations"] > r.provenance["iterations"]


def _face_average(r, scene):
    a = mesh.areas(scene, r.elements)
    v = r.field.values @ LUMA
    return np.array([np.sum((a * v)[r.elements.patch == p]) / np.sum(a[r.elements.patch == p])
                     for p in range(scene.n_patches)])


def test_galerkin_differs_from_the_face_average_on_a_coarse_mesh_and_agrees_finer():
    scene = usdread.read_stage(HOWELL)
    floor = 2
    true = usdrad.bake(HOWELL, write=False, level=2, samples=512)
    t_avg = _face_average(true, scene)[floor]
    a = mesh.areas(scene, true.elements)
    on = true.elements.patch == floor
    t_err = np.sqrt(np.sum((a[on] * (true.field.stderr[on] @ LUMA)) ** 2)) / a[on].sum()
    g0 = usdrad.bake(HOWELL, write=False, method="galerkin", level=0, samples=8192)
    d0 = float(g0.field.values[floor] @ LUMA) - t_avg
    e0 = float(np.hypot(g0.field.stderr[floor] @ LUMA, t_err))
    assert d0 > 4 * e0             # the one-element floor is brighter than its true average
    g2 = usdrad.bake(HOWELL, write=False, method="galerkin", level=2, samples=512)
    d2 = _face_average(g2, scene)[floor] - t_avg
    assert abs(d2) < 0.3 * d0


def test_gather_is_unbiased_in_the_furnace_with_honest_errors():
    r = usdrad.bake(FURNACE, write=False, method="gather", level=2, samples=64, coarse_level=0)
    z = (r.field.values @ LUMA - 4.0) / (r.field.stderr @ LUMA)
    assert np.max(np.abs(z)) < 4.5
    assert 0.4 < np.std(z) < 1.6       # propagated coarse error: neither hidden nor inflated
    assert r.provenance["coarseLevel"] == 0 and r.provenance["coarseRays"] > 0


def test_gather_coarse_level_defaults_to_two_above_the_fine_mesh():
    for level, coarse in ((3, 1), (1, 0)):
        r = usdrad.bake(HOWELL, write=False, method="gather", level=level, samples=4)
        assert r.provenance["coarseLevel"] == coarse
        assert r.provenance["coarseElements"] == 6 * 4**coarse


def test_gather_bias_against_pathtrace_is_small_on_the_cornell_box():
    ref = usdrad.bake(CORNELL, write=False, level=1, samples=2048)
    g = usdrad.bake(CORNELL, write=False, method="gather", level=1, samples=1024,
                    coarse_level=0, coarse_samples=1024)
    rv, gv = ref.field.values @ LUMA, g.field.values @ LUMA
    a = mesh.areas(ref.scene, ref.elements)
    w = a / a.sum()
    mean = np.sum(w * rv)
    assert abs(np.sum(w * (gv - rv))) < 0.02 * mean
    assert np.sqrt(np.sum(w * (gv - rv) ** 2)) < 0.08 * mean


@pytest.mark.parametrize("basis", ["bilinear", "bilinear-nodal", "legendre:1", "haar"])
def test_galerkin_bases_in_the_furnace(basis):
    r = usdrad.bake(FURNACE, write=False, method="galerkin", basis=basis, level=1, samples=64)
    v, e = r.field.values @ LUMA, r.field.stderr @ LUMA
    assert np.all(np.abs(v - 4.0) < 4.5 * e)
    assert np.all(e < 0.5)
    assert r.provenance["residual"] <= 1e-6


def test_galerkin_legendre0_is_galerkin_constant():
    c = usdrad.bake(HOWELL, write=False, method="galerkin", level=1, samples=32)
    leg = usdrad.bake(HOWELL, write=False, method="galerkin", basis="legendre:0", level=1,
                      samples=32)
    np.testing.assert_allclose(leg.field.coeffs[:, 0], c.field.values, rtol=1e-9)


def test_method_and_option_errors_come_before_any_work(tmp_path):
    missing = str(tmp_path / "nowhere.usda")
    for kw, text in [({"method": "radiance"}, "unknown method"),
                     ({"basis": "legendre:4"}, "legendre"), ({"basis": "haar:2"}, "haar"),
                     ({"basis": "wavelet"}, "unknown basis")]:
        with pytest.raises(UsdradError, match=text):
            usdrad.bake(missing, write=False, **kw)
    with pytest.raises(UsdradError, match="coarse-level"):
        usdrad.bake(HOWELL, write=False, method="gather", level=1, coarse_level=2, samples=4)
    with pytest.raises(UsdradError, match="option"):
        usdrad.bake(HOWELL, write=False, level=0, samples=4, coarse_level=0)
    with pytest.raises(UsdradError, match="at least 20 samples"):
        usdrad.bake(HOWELL, write=False, method="galerkin", basis="legendre:3", level=0,
                    samples=16)


def test_cli_methods_and_bases(tmp_path, capsys):
    from pxr import Sdf, Usd, UsdGeom

    out = str(tmp_path / "b.usda")
    assert cli_main(["bake", HOWELL, "-o", out, "--method", "galerkin", "--basis",
                     "legendre:1", "--level", "1", "--samples", "8"]) == 0
    err = capsys.readouterr().err
    assert "galerkin: gauss-seidel" in err and "iterations" in err and "residual" in err
    assert cli_main(["bake", HOWELL, "-o", out, "--method", "gather", "--coarse-level", "0",
                     "--basis", "haar", "--level", "1", "--samples", "8", "--clamp", "-q"]) == 0
    data = Sdf.Layer.FindOrOpen(out).customLayerData["usdrad"]
    assert data["coarseLevel"] == 0 and data["clamp"] and data["basis"] == "haar"
    root = Sdf.Layer.CreateAnonymous("compose.usda")
    root.subLayerPaths = [out, HOWELL]
    stage = Usd.Stage.Open(root)
    floor = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Geom/floor"))
    assert len(floor.GetPrimvar("radiosity").Get()) == 4
    assert floor.GetPrimvar("radiosity:coeffs").GetElementSize() == 6   # levels 0 and 1, RGB
    assert cli_main(["bake", HOWELL, "--basis", "legendre:7"]) == 2
    assert cli_main(["bake", HOWELL, "-o", out, "--coarse-level", "0", "-q"]) == 2


ALL_BASES = ["constant", "bilinear", "bilinear-nodal", "legendre:0", "legendre:1",
             "legendre:2", "legendre:3", "haar", "haar:0.1"]


@pytest.fixture(scope="module")
def howell_reference():
    """Well-converged path-traced bakes of the Howell box: face averages (6, 3) with their
    standard errors, and B at the vertices (the approximation ``bilinear-nodal`` makes)."""
    r = usdrad.bake(HOWELL, write=False, level=1, samples=2048, seed=99)
    n = usdrad.bake(HOWELL, write=False, level=1, samples=2048, seed=99, basis="bilinear-nodal")
    return _face_means(r), (n.field.values, n.field.stderr)


def _face_means(r):
    """Area averages of a bake's field over each face (patch) and their standard errors,
    elements' errors taken as independent: two (P, 3) arrays."""
    scene, el = r.scene, r.elements
    a = mesh.areas(scene, el)
    means = element_means(scene, el, r.vertices, r.field)
    cen = np.where((scene.kind[el.patch] == QUAD)[:, None], 0.5, 1 / 3) * np.ones((len(el), 2))
    se = r.field.evaluate_stderr(scene, el, r.vertices, np.arange(len(el)), cen)
    out, err = np.zeros((scene.n_patches, 3)), np.zeros((scene.n_patches, 3))
    for p in range(scene.n_patches):
        on = el.patch == p
        w = a[on] / a[on].sum()
        out[p] = w @ means[on]
        err[p] = np.sqrt((w**2) @ se[on] ** 2)
    return out, err


@pytest.mark.parametrize("method", ["pathtrace", "gather", "galerkin"])
def test_every_basis_with_every_method_agrees_with_path_tracing(method, howell_reference):
    """Face averages of every method x basis against a converged path-traced bake: within
    5 combined standard errors (a field whose layout, scale or projection were wrong, or whose
    reported errors were too small, would fail), and with the layout the basis declares.
    Projections keep each face's integral (its indicator lies in every basis' space: the
    faces meet at creases); ``bilinear-nodal`` interpolates instead, so its vertex values are
    compared with path-traced B at the vertices."""
    (ref, ref_err), nodal = howell_reference
    for b in ALL_BASES:
        r = usdrad.bake(HOWELL, write=False, method=method, basis=b, level=1, samples=20)
        assert r.field.values.shape[0] == {"uniform": len(r.elements), "vertex": r.vertices.n,
                                           "faceVarying": int(r.vertices.face_counts.sum())}[
            r.field.interpolation], b
        got, err = (r.field.values, r.field.stderr) if b == "bilinear-nodal" else _face_means(r)
        ref, ref_err = nodal if b == "bilinear-nodal" else howell_reference[0]
        z = np.abs(got - ref) / np.sqrt(err**2 + ref_err**2)
        assert np.all(np.isfinite(got)) and z.max() < 5.0, (b, z.max())


def test_every_bundled_stage_bakes_with_some_method_and_basis(tmp_path):
    names = sorted(f for f in os.listdir(STAGES) if f.endswith(".usda")
                   and ".radiosity" not in f)
    combos = [(m, b) for b in ALL_BASES for m in ("pathtrace", "gather", "galerkin")]
    for i, name in enumerate(names):
        m, b = combos[(5 * i) % len(combos)]
        out = str(tmp_path / f"{i}.usda")
        r = usdrad.bake(os.path.join(STAGES, name), out, method=m, basis=b, level=1, samples=20)
        assert os.path.exists(out) and np.all(np.isfinite(r.field.values)), (name, m, b)


@pytest.mark.parametrize("method,basis", [("galerkin", "constant"), ("galerkin", "bilinear"),
                                          ("pathtrace", "legendre:1")])
def test_reported_errors_match_the_spread_over_seeds(method, basis):
    vals, errs = [], []
    for seed in range(12):
        r = usdrad.bake(HOWELL, write=False, method=method, basis=basis, level=1, samples=64,
                        seed=seed)
        vals.append(r.field.values @ LUMA)
        errs.append(r.field.stderr @ LUMA)
    ratio = np.std(vals, axis=0, ddof=1) / np.mean(errs, axis=0)
    assert 0.6 < np.median(ratio) < 1.4
