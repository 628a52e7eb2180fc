"""Dual-basis identities, Gram matrices and the L2 projection (exact, no Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest
from support.analytic import duals
from support.scenes import (
    UNIT,  # noqa: E402
    one_patch_scene,
)

from usdrad import bases, mesh
from usdrad.bases import shape_functions
from usdrad.bases.bilinear import assemble_gram
from usdrad.scene import TRI


def test_1d_linear_duals():
    x, w = np.polynomial.legendre.leggauss(8)
    x, w = 0.5 * (x + 1), 0.5 * w
    phi = np.stack([x, 1 - x], 1)
    d = duals(phi, w)
    np.testing.assert_allclose(d[:, 0], 6 * x - 2, atol=1e-12)
    np.testing.assert_allclose(d[:, 1], 4 - 6 * x, atol=1e-12)
    np.testing.assert_allclose((d * w[:, None]).T @ phi, np.eye(2), atol=1e-12)


def test_bilinear_gram_and_inverse_on_unit_square():
    s = one_patch_scene(UNIT)
    m = shape_functions.element_mass(s, mesh.roots(s))[0]
    diag, edge, opposite = 1 / 9, 1 / 18, 1 / 36
    expect = np.array([[diag, edge, opposite, edge], [edge, diag, edge, opposite],
                       [opposite, edge, diag, edge], [edge, opposite, edge, diag]])
    np.testing.assert_allclose(m, expect, atol=1e-14)
    inv = np.linalg.inv(m)
    np.testing.assert_allclose(np.diag(inv), 16, atol=1e-9)
    assert inv[0, 1] == pytest.approx(-8) and inv[0, 2] == pytest.approx(4)


def test_linear_triangle_gram():
    s = one_patch_scene([(0, 0, 0), (2, 0, 0), (0, 3, 0)], TRI)
    m = shape_functions.element_mass(s, mesh.roots(s))[0, :3, :3]
    area = 3.0
    np.testing.assert_allclose(m, area / 12 * (np.ones((3, 3)) + np.eye(3)), atol=1e-13)


def exact_projection(scene, el, f, basis_name, order=8):
    """Project ``f(x)`` with a Gauss rule in place of Monte Carlo samples."""
    vt = mesh.vertices(scene, el)
    proj = (bases.BilinearProjector(scene, el, vt, batches=1) if basis_name == "bilinear"
            else bases.ConstantProjector(scene, el))
    qp, qw, tp, tw = mesh.quadrature(order)
    tri = scene.kind[el.patch] == TRI
    st = np.where(tri[:, None, None], tp[None], qp[None])
    w = np.where(tri[:, None], tw[None], qw[None])
    pts = mesh.evaluate(scene, el, st)
    vals = f(pts.x)
    proj.add(np.arange(len(el)), st, w * pts.jac, np.repeat(vals[..., None], 3, -1))
    return proj, vt


def test_projection_of_x_squared_overshoots():
    s = one_patch_scene(UNIT)
    el = mesh.roots(s)
    proj, vt = exact_projection(s, el, lambda x: x[..., 0] ** 2, "bilinear")
    # finish() with one batch has no stderr; solve directly for the coefficients
    g = assemble_gram(s, el, vt).toarray()
    c = np.linalg.solve(g, proj.b[:-1, 0, 0])
    # vertex order follows the welded table: read back by position
    pos = mesh.vertex_points(s, el, vt).x[:, 0]
    by_corner = {tuple(np.round(p[:2]).astype(int)): ci for p, ci in zip(pos, c)}
    expect = {(0, 0): -1 / 6, (1, 0): 5 / 6, (1, 1): 5 / 6, (0, 1): -1 / 6}
    for k, v in expect.items():
        assert by_corner[k] == pytest.approx(v, abs=1e-12)
    assert min(c) < 0  # the projection of a non-negative function goes negative


def test_constant_projection_is_element_mean_with_jacobian():
    folded = [(0, 0, 0), (1, 0, 0), (1.2, 1.1, 0.4), (0, 1, 0)]
    s = one_patch_scene(folded)
    el = mesh.uniform(s, 2)
    proj, _ = exact_projection(s, el, lambda x: x[..., 2] + 1.0, "constant", order=10)
    f = proj.finish()
    # mean of z + 1 over each element, by a much finer rule
    fine, _ = exact_projection(s, el, lambda x: x[..., 2] + 1.0, "constant", order=24)
    np.testing.assert_allclose(f.values, fine.finish().values, rtol=1e-9)
    assert np.all(f.values[:, 0] >= 1.0)


def test_bilinear_projection_reproduces_bilinear_functions_with_hanging_nodes():
    s = one_patch_scene(UNIT)
    el = mesh.uniform(s, 1)
    el = mesh.refine(s, el, np.array([True, False, False, False]))
    proj, vt = exact_projection(s, el, lambda x: 2 * x[..., 0] + 3 * x[..., 1] + 1, "bilinear")
    assert vt.hanging.size == 2
    c = vt.constraint_matrix()
    g = assemble_gram(s, el, vt)
    free = np.linalg.solve((c.T @ g @ c).toarray(), c.T @ proj.b[:-1, 0, 0])
    vals = c @ free
    pos = mesh.vertex_points(s, el, vt).x[:, 0]
    np.testing.assert_allclose(vals, 2 * pos[:, 0] + 3 * pos[:, 1] + 1, atol=1e-11)
