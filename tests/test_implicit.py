"""Implicit prims (Sphere, Cube, Cylinder, Cone, Capsule, their _1 variants, Plane): exact
patches, written as Meshes on the exact surface, convex ones at B = rho pi L under a dome."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import composed, implicit_stage

import usdrad

RHO = 0.5
CENTRE = np.array([0.3, -0.2, 0.1])


def _axis_frame(axis):
    return {"X": (1, 2, 0), "Y": (2, 0, 1), "Z": (0, 1, 2)}[axis]


def _distance(kind, p, attrs):
    """Distance of local points p (n, 3) from the exact surface of the prim."""
    axis = attrs.get("axis", "Z")
    i, j, k = _axis_frame(axis)
    if kind == "Sphere":
        return np.abs(np.linalg.norm(p, axis=1) - attrs["radius"])
    if kind == "Cube":
        return np.abs(np.abs(p).max(axis=1) - attrs["size"] / 2)
    rad, z = np.hypot(p[:, i], p[:, j]), p[:, k]
    h = attrs["height"]
    if kind.startswith("Capsule"):
        zc = np.clip(z, -h / 2, h / 2)
        return np.abs(np.hypot(rad, z - zc) - attrs.get("radius", attrs.get("radiusTop")))
    r0 = attrs.get("radiusBottom", attrs.get("radius"))
    r1 = attrs.get("radiusTop", 0.0 if kind == "Cone" else attrs.get("radius"))
    t = (z + h / 2) / h
    side = np.abs(rad - ((1 - t) * r0 + t * r1))
    cap = np.where((np.abs(z - h / 2) < 1e-6) & (rad <= r1 + 1e-6), 0.0, np.inf)
    cap = np.minimum(cap, np.where((np.abs(z + h / 2) < 1e-6) & (rad <= r0 + 1e-6), 0.0,
                                   np.inf))
    return np.minimum(side, cap)


CONVEX = [("Sphere", dict(radius=1.5)), ("Cube", dict(size=1.5)),
          ("Cylinder", dict(radius=0.5, height=2.0, axis="X")),
          ("Cone", dict(radius=1.0, height=1.5, axis="Y")),
          ("Capsule", dict(radius=0.5, height=1.0)),
          ("Cylinder_1", dict(radiusTop=0.2, radiusBottom=1.0, height=1.0)),
          ("Capsule_1", dict(radiusTop=0.4, radiusBottom=0.4, height=0.5, axis="X"))]


@pytest.mark.parametrize("kind,attrs", CONVEX, ids=[c[0] for c in CONVEX])
def test_convex_implicit_prims_under_a_dome(tmp_path, kind, attrs):
    """Every ray leaving a convex body escapes: B = rho * pi * L everywhere (a z-test per
    element; |J| varies over curved elements, which is the only noise). The composed prim
    is a Mesh (subdivisionScheme none) whose points lie on the exact surface (float32) and
    whose normals are the surface's."""
    from pxr import UsdGeom

    src = implicit_stage(tmp_path / "s.usda", kind, albedo=RHO, **attrs)
    out = tmp_path / "s.radiosity.usda"
    res = usdrad.bake(src, str(out), level=1, samples=16, progress=False)
    b = res.field.values[:, 0]
    se = res.field.stderr[:, 0]
    exact = RHO * np.pi
    assert np.all(np.abs(b - exact) <= 4.5 * se + 1e-5)
    assert abs(b.mean() - exact) <= 4 * np.sqrt((se ** 2).sum()) / b.size + 1e-5
    stage = composed(out, src)
    prim = stage.GetPrimAtPath("/World/shape")
    assert prim.GetTypeName() == "Mesh"
    m = UsdGeom.Mesh(prim)
    assert m.GetSubdivisionSchemeAttr().Get() == "none"
    p = np.asarray(m.GetPointsAttr().Get(), np.float64)
    size = max(attrs.get("radius", 0), attrs.get("size", 0), attrs.get("height", 0), 1.0)
    assert _distance(kind, p, attrs).max() < 2e-6 * size
    if kind == "Cube":              # flat faces, welded face by face: no normals needed
        assert m.GetNormalsAttr().Get() is None
        return
    n = np.asarray(m.GetNormalsAttr().Get(), np.float64)
    assert m.GetNormalsInterpolation() == "vertex" and len(n) == len(p)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-6)
    # outward: the normal points away from the body's axis (or centre)
    i, j, k = _axis_frame(attrs.get("axis", "Z"))
    away = p.copy()
    if kind not in ("Sphere", "Cube"):
        h = attrs["height"] / 2
        away[:, k] = np.where(np.abs(p[:, k]) >= h - 1e-6, p[:, k], 0.0) \
            if not kind.startswith("Capsule") else p[:, k] - np.clip(p[:, k], -h, h)
    assert np.all(np.einsum("ij,ij->i", n, away) > 0)


def test_a_plane_is_double_sided_and_lit_on_both_sides(tmp_path):
    """UsdGeomPlane's doubleSided fallback is true: both sides see a full sky."""
    src = implicit_stage(tmp_path / "p.usda", "Plane", albedo=RHO, width=2.0, length=1.0)
    out = tmp_path / "p.radiosity.usda"
    res = usdrad.bake(src, str(out), level=1, samples=8, progress=False)
    assert res.back_parts, "the back side was not baked"
    for part in (res.parts[0], res.back_parts[0]):
        np.testing.assert_allclose(part.field.values, RHO * np.pi, atol=1e-5)
    stage = composed(out, src)
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/shape"))
    assert pv.GetPrimvar("radiosity:back").GetInterpolation() == \
        pv.GetPrimvar("radiosity").GetInterpolation()
    assert len(pv.GetPrimvar("radiosity:back:stderr").Get()) == \
        len(pv.GetPrimvar("radiosity").Get())
