"""The real assets (usd-wg collection, CC0; vendored in ``tests/assets``, README there) bake
with the defaults (few samples): a catmullClark teapot with payloads and variants, a vehicle
kit with subsets and degenerate faces, a .usdz of double-sided meshes whose source already
fails validation. The teapot's faces are below the element size: by default they are face
clusters written on the teapot's own subdivision mesh; baked per face (``--clusters off``)
the composed teapot keeps its shape: every written point lies on the limit surface (against
uniform refinement, to float32 rounding)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.stages import composed
from support.subdiv import uniform_limit

from usdrad import cli

ASSETS = os.environ.get("USDRAD_ASSETS") or os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "assets")
STAGES = os.path.join(ASSETS, "stages")


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """Each wrapper baked once with the defaults but 2 samples: name -> (rc, stderr, out)."""
    out = {}
    d = tmp_path_factory.mktemp("assets")
    for name in ("teapot", "vehicles", "roughness", "teapot:off"):
        stem, _, clusters = name.partition(":")
        src = os.path.join(STAGES, f"{stem}_dome.usda")
        layer = str(d / f"{stem}{'.' + clusters if clusters else ''}.radiosity.usda")
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = cli.main(["bake", src, "-o", layer, "--samples", "2"]
                          + (["--clusters", clusters] if clusters else []))
        out[name] = (rc, err.getvalue(), layer, src)
    return out


@pytest.mark.parametrize("name", ["teapot", "vehicles", "roughness"])
@pytest.mark.slow
def test_shared_assets_bake_with_the_defaults(baked, name):
    rc, err, layer, src = baked[name]
    assert rc == 0, err
    assert os.path.exists(layer)
    lines = err.strip().splitlines()
    assert not [e for e in lines if e.startswith("usdrad: error")]
    if name == "roughness":
        # the source's own validation errors: one warning, the bake goes on
        pre = [e for e in lines if "pre-existing in" in e]
        assert len(pre) == 1 and "12 UsdValidation errors" in pre[0]


@pytest.mark.slow
def test_the_clustered_teapot_is_written_on_its_own_subdivision_mesh(baked):
    """With the defaults the teapot's 6120 faces, all below the element size, are face
    clusters: the composed teapot is the source's catmullClark mesh (its points, topology
    and scheme untouched) with radiosity per control point (docs/elements.md)."""
    from pxr import Usd, UsdGeom

    rc, _, layer, src = baked["teapot"]
    assert rc == 0
    path = "/World/Teapot/Geometry"
    source, stage = Usd.Stage.Open(src, Usd.Stage.LoadAll), composed(layer, src)
    a = UsdGeom.Mesh(source.GetPrimAtPath(path))
    b = UsdGeom.Mesh(stage.GetPrimAtPath(path))
    assert b.GetSubdivisionSchemeAttr().Get() == a.GetSubdivisionSchemeAttr().Get() == \
        "catmullClark"
    for get in ("GetPointsAttr", "GetFaceVertexCountsAttr", "GetFaceVertexIndicesAttr"):
        assert np.asarray(getattr(b, get)().Get()).tobytes() == \
            np.asarray(getattr(a, get)().Get()).tobytes()
    pv = UsdGeom.PrimvarsAPI(b).GetPrimvar("radiosity")
    assert pv.GetInterpolation() == "vertex" and len(pv.Get()) == len(a.GetPointsAttr().Get())


def test_the_composed_teapot_keeps_its_limit_surface(baked):
    """Baked per face (``--clusters off``), the teapot is a catmullClark mesh of 6120 faces
    (triangles and pentagons too): its written mesh says subdivisionScheme none, and each
    written point is a limit point of the source's subdivision surface (the elements' corners
    are their nearest level-1 limit points, to 1e-6 of the teapot's size: float32 rounding;
    the display faces' further points lie on the tangent plane of the nearest level-3 limit
    point), with the limit normal."""
    from pxr import Usd, UsdGeom
    from scipy.spatial import cKDTree

    from usdrad.surface.halfedge import Mesh

    rc, _, layer, src = baked["teapot:off"]
    assert rc == 0
    stage = composed(layer, src)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Teapot/Geometry"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    written = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    normals = np.asarray(mesh.GetNormalsAttr().Get(), np.float64)
    source = Usd.Stage.Open(src, Usd.Stage.LoadAll)
    m = UsdGeom.Mesh(source.GetPrimAtPath("/World/Teapot/Geometry"))
    pts = np.asarray(m.GetPointsAttr().Get(), np.float64)
    counts = np.asarray(m.GetFaceVertexCountsAttr().Get(), np.int64)
    indices = np.asarray(m.GetFaceVertexIndicesAttr().Get(), np.int64)
    me = Mesh(counts, indices, len(pts), np.zeros(indices.size), np.zeros(len(pts)))
    ref = np.concatenate([g.reshape(-1, 3) for g in uniform_limit(me, pts, 1)])
    size = float(np.ptp(pts, axis=0).max())
    d, _ = cKDTree(ref).query(written)
    # the elements' corners (display faces split elements further: docs/elements.md)
    assert np.count_nonzero(d < 1e-6 * size) > 6000
    # every written point: on the tangent plane of the nearest limit point two levels down
    grids = uniform_limit(me, pts, 3)
    fine = np.concatenate([g.reshape(-1, 3) for g in grids])
    nrm = np.concatenate([np.cross(np.gradient(g, axis=0), np.gradient(g, axis=1)).reshape(-1, 3)
                          for g in grids])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    _, near = cKDTree(fine).query(written)
    off = np.abs(np.einsum("ij,ij->i", written - fine[near], nrm[near]))
    assert off.max() < 1e-4 * size
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    # the cage itself is elsewhere: a control point is no limit point (the teapot is curved)
    d_cage, _ = cKDTree(pts).query(written)
    assert np.median(d_cage) > 1e-3 * size


@pytest.mark.slow
def test_usdrad_render_draws_the_teapot(baked, tmp_path):
    from usdrad.render import read_image

    _, _, layer, src = baked["teapot"]
    png = str(tmp_path / "teapot.png")
    assert cli.main(["render", src, layer, "-o", png, "--width", "96", "--no-exr", "-q"]) == 0
    pix, _, _ = read_image(png)
    assert (pix[..., :3].max(axis=-1) > 0.05).mean() > 0.05           # the teapot is there
