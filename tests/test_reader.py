"""Reading stages: instancing, transforms, per-face materials, n-gons, orientation, holes."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import STAGES, square, write_stage

from usdrad import mesh
from usdrad.errors import UsdradError
from usdrad.usd import read as usdread


@pytest.fixture(scope="module")
def instanced():
    return usdread.read_stage(f"{STAGES}/instanced.usda")


def test_instances_are_separate_prims_with_their_own_transforms(instanced):
    paths = [p.path for p in instanced.prims]
    crates = [p for p in instanced.prims if p.instance_root]
    assert [p.path for p in crates] == [f"/World/Crates/crate_{i}/box" for i in range(3)]
    assert all(p.instance_root == p.path.rsplit("/", 1)[0] for p in crates)
    assert len(set(paths)) == len(paths)
    tops = []
    for p in crates:
        idx = paths.index(p.path)
        tops.append(instanced.corners[instanced.prim == idx][..., 2].max())
    np.testing.assert_allclose(tops, [1.0, 0.6, 0.8], atol=1e-6)  # the authored scales


def test_per_face_material_subsets(instanced):
    idx = [p.path for p in instanced.prims].index("/World/Crates/crate_0/box")
    sel = instanced.prim == idx
    by_face = dict(zip(instanced.face[sel].tolist(), instanced.albedo[sel].tolist()))
    np.testing.assert_allclose(by_face[0], [0.1, 0.2, 0.7], atol=1e-6)  # the "caps" subset
    np.testing.assert_allclose(by_face[1], [0.1, 0.2, 0.7], atol=1e-6)
    for f in (2, 3, 4, 5):
        np.testing.assert_allclose(by_face[f], [0.7, 0.1, 0.1], atol=1e-6)


def test_ngon_is_split_into_patches_covering_its_area(instanced):
    idx = [p.path for p in instanced.prims].index("/World/Geom/pad")
    sel = np.flatnonzero(instanced.prim == idx)
    assert len(sel) == 4  # a hexagon is four triangles
    el = mesh.roots(instanced).take(sel)
    hexagon_area = 3 * np.sqrt(3) / 2 * 0.6**2
    assert mesh.areas(instanced, el).sum() == pytest.approx(hexagon_area, rel=1e-6)


def test_left_handed_mesh_faces_front(instanced):
    idx = [p.path for p in instanced.prims].index("/World/Geom/wall")
    el = mesh.roots(instanced).take(np.flatnonzero(instanced.prim == idx))
    np.testing.assert_allclose(mesh.centroids(instanced, el).normal[0, 0], [1, 0, 0], atol=1e-12)


def test_lights_and_their_colours(instanced):
    kinds = sorted(type(lt).__name__ for lt in instanced.lights)
    assert kinds == ["DiskLight", "SphereLight"]
    sphere = next(lt for lt in instanced.lights if type(lt).__name__ == "SphereLight")
    assert sphere.radiance[0] > sphere.radiance[2]  # 4000 K is warm


def test_holes_are_skipped_and_concave_quads_split(tmp_path):
    from pxr import Usd, UsdGeom

    dart = [(0, 0, 0), (2, 0, 0), (0.5, 0, 0.5), (0, 0, 2)]  # concave quad
    path = write_stage(tmp_path / "h.usda", [
        dict(name="m", faces=[square(0, 0, 0, 1), square(3, 0, 0, 1), dart[::-1]],
             albedo=(.5, .5, .5), emission=(1, 1, 1))])
    st = Usd.Stage.Open(path)
    UsdGeom.Mesh(st.GetPrimAtPath("/World/m")).CreateHoleIndicesAttr([1])
    st.Save()
    s = usdread.read_stage(path)
    assert sorted(set(s.face.tolist())) == [0, 2]
    assert (s.face == 2).sum() == 2 and np.all(s.kind[s.face == 2] == 3)
    area = mesh.areas(s, mesh.roots(s).take(np.flatnonzero(s.face == 2))).sum()
    assert area == pytest.approx(0.5 * 2 * 0.5 + 0.5 * 2 * 0.5)


def test_albedo_above_one_is_refused(tmp_path):
    # exactly 1 is clamped to 0.99 with a warning (tests/test_mtlx.py)
    path = write_stage(tmp_path / "a.usda", [
        dict(name="m", faces=[square(0, 0, 0, 1)], albedo=(1.01, 0.5, 0.5), emission=(1, 1, 1))])
    with pytest.raises(UsdradError, match=r"a\.usda:/World/m: .*albedo .* outside \[0, 1\)"):
        usdread.read_stage(path)


def test_quads_with_a_repeated_corner_read_as_the_loop_cuts_them(tmp_path, monkeypatch):
    from usdrad.usd import mesh_prims

    dart = [(0, 0, 0), (2, 0, 0), (0.5, 0, 0.5), (0, 0, 2)][::-1]   # concave: the loop
    pinched = [(5, 0, 0), (5, 0, 1), (6, 0, 1), (6, 0, 1)]          # corner 2 repeated
    path = write_stage(tmp_path / "p.usda", [
        dict(name="m", faces=[pinched, dart, square(9, 0, 0, 1), pinched[1:] + pinched[:1]],
             albedo=(.5, .5, .5), emission=(1, 1, 1))])
    fast = usdread.read_stage(path)
    monkeypatch.setattr(mesh_prims, "_collapsed_quads", lambda *a: None)
    slow = usdread.read_stage(path)
    for name in ("kind", "corners", "face", "points", "fvert"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name)), name
    tri = fast.face == 0
    assert tri.sum() == 1 and fast.kind[tri][0] == 3
    assert mesh.areas(fast, mesh.roots(fast).take(np.flatnonzero(tri))).sum() == \
        pytest.approx(0.5)
    assert fast.face.tolist() == [2, 0, 1, 1, 3]   # convex quads first, then the cut faces in order
