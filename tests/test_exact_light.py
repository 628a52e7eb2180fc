"""Next-event estimation of planar emitters by their exact unoccluded light
(:mod:`usdrad.trace.polygon`, :meth:`usdrad.trace.lights.Emitters._exact`): the polygon
formula against Howell's configuration factors and numeric integration, the sampler's density,
and the path tracer's direct light in a penumbra against its exact value."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.analytic import parallel_rectangles, perpendicular_rectangles
from support.stability import patches_of

from usdrad.sampling import combine
from usdrad.trace import Engine, radiosity_at
from usdrad.trace.polygon import exact_samples, polygon_rows, projected_solid_angles
from usdrad.usd.read import read_stage

STAGES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "stages")
Z = 4.0


def _phi(corners, normal, x, n):
    """Phi of one polygon (k, 3) facing ``normal`` at points x, n (m, 3): (m,)."""
    rows = polygon_rows(np.asarray(corners, float)[None], np.asarray(normal, float)[None],
                        np.ones((1, 3)))
    out = np.zeros((len(x), 1))
    projected_solid_angles(rows, np.ascontiguousarray(x, float), np.ascontiguousarray(n, float),
                           out)
    return out[:, 0]


def _gauss_square(a, b, k):
    """Gauss-Legendre points and weights over [0, a] x [0, b]: (k*k, 2), (k*k,)."""
    g, w = np.polynomial.legendre.leggauss(k)
    u, wu = (g + 1) * a / 2, w * a / 2
    v, wv = (g + 1) * b / 2, w * b / 2
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return np.c_[uu.ravel(), vv.ravel()], np.outer(wu, wv).ravel()


def test_corner_of_a_parallel_rectangle_is_howells_point_factor():
    # Howell B-3: a point under one corner of an a x b rectangle at height c
    for a, b, c in [(1.0, 1.0, 1.0), (2.0, 0.5, 0.7), (0.1, 3.0, 2.0)]:
        x_, y_ = a / c, b / c
        f = (x_ / np.sqrt(1 + x_ * x_) * np.arctan(y_ / np.sqrt(1 + x_ * x_))
             + y_ / np.sqrt(1 + y_ * y_) * np.arctan(x_ / np.sqrt(1 + y_ * y_))) / (2 * np.pi)
        rect = [(0, 0, c), (a, 0, c), (a, b, c), (0, b, c)]
        got = _phi(rect, (0, 0, -1), [[0, 0, 0]], [[0, 0, 1.0]])[0] / np.pi
        assert got == pytest.approx(f, rel=1e-12)
        # seen from behind its emitting side, or with the rectangle's corners reversed
        assert _phi(rect, (0, 0, 1), [[0, 0, 0]], [[0, 0, 1.0]])[0] == 0.0
        assert _phi(rect[::-1], (0, 0, -1), [[0, 0, 0]], [[0, 0, 1.0]])[0] / np.pi == \
            pytest.approx(f, rel=1e-12)


def test_rectangle_pairs_integrate_to_howells_area_factors():
    """Phi / pi averaged over a receiving rectangle is the area-to-area factor (C-11, C-14)."""
    a, b, c = 1.0, 0.6, 0.8
    st, w = _gauss_square(a, b, 24)
    x = np.c_[st, np.zeros(len(st))]
    up = np.tile([0, 0, 1.0], (len(st), 1))
    top = [(0, 0, c), (a, 0, c), (a, b, c), (0, b, c)]
    f = (w @ _phi(top, (0, 0, -1), x, up)) / (a * b) / np.pi
    assert f == pytest.approx(parallel_rectangles(a, b, c), rel=1e-9)
    # perpendicular, sharing the edge of length l along y: the emitter stands on x = 0
    l_, w_, h_ = 1.0, 0.7, 0.4
    # the integrand has a logarithmic edge singularity: grade the points towards the edge
    g, gw = np.polynomial.legendre.leggauss(48)
    t = (g + 1) / 2
    u, uw = w_ * t ** 3, w_ * 3 * t ** 2 * gw / 2
    v, vw = (g + 1) * l_ / 2, gw * l_ / 2
    uu, vv = np.meshgrid(u, v, indexing="ij")
    x = np.c_[uu.ravel(), vv.ravel(), np.zeros(uu.size)]
    wall = [(0, 0, 0), (0, l_, 0), (0, l_, h_), (0, 0, h_)]
    phi = _phi(wall, (1, 0, 0), x, np.tile([0, 0, 1.0], (len(x), 1)))
    f = (np.outer(uw, vw).ravel() @ phi) / (w_ * l_) / np.pi
    assert f == pytest.approx(perpendicular_rectangles(l_, w_, h_), rel=1e-6)


def test_a_triangle_across_the_horizon_is_clipped_to_its_part_in_front():
    rng = np.random.default_rng(4)
    tri = np.array([(-0.4, -0.3, 0.9), (0.8, 0.1, -0.5), (0.2, 0.9, 0.6)])
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    en = np.cross(e1, e2)
    en /= np.linalg.norm(en)
    en = en if tri[0] @ en < 0 else -en    # the origin in front of the emitting side
    # midpoint quadrature of cos+ cos_y / r^2 dA over a fine split of the triangle
    k = 900
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    keep = i + j < k
    s, t = (i[keep] + 1 / 3) / k, (j[keep] + 1 / 3) / k
    s2, t2 = (i[keep & (i + j < k - 1)] + 2 / 3) / k, (j[keep & (i + j < k - 1)] + 2 / 3) / k
    s, t = np.r_[s, s2], np.r_[t, t2]
    y = tri[0] + s[:, None] * e1 + t[:, None] * e2
    da = np.linalg.norm(np.cross(e1, e2)) / 2 / (k * k)
    origin = np.zeros(3)
    for _ in range(6):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = y - origin
        r2 = np.einsum("ij,ij->i", d, d)
        cos_x = np.maximum(d @ n, 0) / np.sqrt(r2)
        cos_y = -(d @ en) / np.sqrt(r2)
        ref = np.sum(cos_x * cos_y / r2) * da
        got = _phi(tri, en, origin[None], n[None])[0]
        assert 0 < (d @ n > 0).mean() < 1        # the plane cuts the triangle
        assert got == pytest.approx(ref, rel=2e-4)


def test_the_sampler_draws_in_proportion_to_the_cosine_and_weighs_the_exact_light():
    """Directions over two triangles (one across the horizon) with density cos+ / Phi:
    their mean direction and their split between the triangles match quadrature."""
    tris = np.array([[(-0.5, -0.5, 1.0), (0.5, -0.5, 1.0), (0.5, 0.5, 1.0)],
                     [(1.0, -0.3, -0.4), (1.0, 0.6, -0.4), (1.0, 0.2, 0.8)]])
    normals = np.array([(0, 0, -1.0), (-1.0, 0, 0)])
    radiance = np.array([(1.0, 2.0, 0.5), (3.0, 1.0, 1.0)])
    poly = polygon_rows(tris, normals, radiance)
    m = 200_000
    rng = np.random.default_rng(7)
    x = np.zeros((m, 3))
    n = np.tile([0.0, 0.0, 1.0], (m, 1))
    ok, q, w, t = np.empty(m, bool), np.empty(m, np.int64), np.empty((m, 3)), np.empty(m)
    g = np.empty((m, 3))
    seed = combine(np.arange(m, dtype=np.uint64), np.uint64(3))
    exact_samples(poly, x, n, rng.random(m), rng.random(m), rng.random(m), seed, ok, q, w, t, g)
    g_all = g.copy()
    phi = np.array([_phi(tris[k], normals[k], x[:1], n[:1])[0] for k in range(2)])
    assert 0 < phi[1] < phi[0]
    assert ok.mean() > 0.999
    w, q, g, t = w[ok], q[ok], g[ok], t[ok]
    # each sample hits its triangle's plane in front of the point, along a unit direction
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1.0, atol=1e-12)
    hit = w * t[:, None]
    np.testing.assert_allclose(np.einsum("ij,ij->i", hit - tris[q, 0], normals[q]), 0.0,
                               atol=1e-9)
    assert np.all(w[:, 2] > 0)
    luma = radiance @ np.array([0.2126, 0.7152, 0.0722])
    share = luma * phi / (luma * phi).sum()
    frac = (q == 0).mean()
    assert abs(frac - share[0]) < Z * np.sqrt(share[0] * share[1] / q.size)
    # the weights average (over misses too) to the exact unoccluded light
    exact = radiance.T @ phi
    for c in range(3):
        assert abs(g_all[:, c].mean() - exact[c]) < Z * g_all[:, c].std() / np.sqrt(m) + 1e-12
    # mean direction on triangle 1 (cut by the horizon) against quadrature of cos+ w dw
    k = 600
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    keep = i + j < k - 1
    s, u = (i[keep] + 0.5) / k, (j[keep] + 0.5) / k
    v0, e1, e2 = tris[1, 0], tris[1, 1] - tris[1, 0], tris[1, 2] - tris[1, 0]
    y = v0 + s[:, None] * e1 + u[:, None] * e2
    r = np.linalg.norm(y, axis=1)
    d = y / r[:, None]
    dens = np.maximum(d[:, 2], 0) * (-(d @ normals[1])) / r ** 2
    ref = (dens[:, None] * d).sum(0) / dens.sum()
    on = w[q == 1]
    se = on.std(0) / np.sqrt(on.shape[0])
    assert np.all(np.abs(on.mean(0) - ref) < Z * se + 2e-3 * np.abs(ref).max()), \
        (on.mean(0), ref)


def _visible_lamp(a):
    """The part of shadow_edge's lamp ([-0.05, 0.05]^2 at y = 2, facing down) that floor
    point (a, 0, 0) sees past the occluder ([-0.3, 0.3]^2 at y = 0.5): rectangles
    (p0, p1, q0, q1) in lamp coordinates."""
    s0, s1 = -1.2 - 3 * a, 1.2 - 3 * a      # the occluder's shadow on the lamp's plane, in x
    out = []
    if s0 > -0.05:
        out.append((-0.05, min(s0, 0.05), -0.05, 0.05))
    if s1 < 0.05:
        out.append((max(s1, -0.05), 0.05, -0.05, 0.05))
    return out    # in z the shadow (-1.2, 1.2) covers the lamp


def test_direct_light_in_a_penumbra_is_unbiased_and_quieter():
    """Floor points across the occluder's penumbra, direct light only: the estimate within
    4 sigma of the exact visible-lamp integral (Lambert's formula on the lamp's visible
    rectangles), no noise where the lamp is in full view, and no more than area sampling's
    anywhere."""
    scene = read_stage(os.path.join(STAGES, "shadow_edge.usda"))
    patch_id = patches_of(scene, "floor")[0]
    xs = np.r_[np.linspace(0.37, 0.43, 13), 0.1, 0.9]
    x = np.c_[xs, np.zeros_like(xs), np.zeros_like(xs)]
    nrm = np.tile([0.0, 1.0, 0.0], (len(xs), 1))
    exact = np.zeros(len(xs))
    for i, a in enumerate(xs):
        for p0, p1, q0, q1 in _visible_lamp(a):
            rect = [(p0, 2, q0), (p1, 2, q0), (p1, 2, q1), (p0, 2, q1)]
            exact[i] += _phi(rect, (0, -1, 0), x[i:i + 1], nrm[i:i + 1])[0]
    exact *= 0.7 * 50                    # floor albedo x lamp radiance (emissiveColor)
    spp = 4096
    keys = combine(np.full(len(xs) * spp, 5, np.uint64), np.arange(len(xs) * spp,
                                                                   dtype=np.uint64))
    stats = {}
    for on in (True, False):
        eng = Engine.build(scene, exact=on)
        assert bool(eng.emitters.exact.any()) == on
        b = radiosity_at(eng, np.repeat(x, spp, 0), np.repeat(nrm, spp, 0),
                         np.full(len(xs) * spp, patch_id), keys, max_bounces=1)
        eng.close()
        b = b[:, 0].reshape(len(xs), spp)
        stats[on] = b.mean(1), b.std(1, ddof=1)
    for on in (True, False):
        mean, sd = stats[on]
        assert np.all(np.abs(mean - exact) <= Z * sd / np.sqrt(spp) + 1e-6 * exact.max()), \
            (on, mean, exact, sd)
    sd_new, sd_old = stats[True][1], stats[False][1]
    s0, s1 = -1.2 - 3 * xs, 1.2 - 3 * xs     # as _visible_lamp
    full = (s1 <= -0.05) | (s0 >= 0.05)      # the lamp in full view
    umbra = (s0 <= -0.05) & (s1 >= 0.05)
    assert full.sum() >= 2 and umbra.sum() >= 2 and (~full & ~umbra).sum() >= 5
    assert np.all(sd_new[full] < 1e-6 * exact.max()) and np.all(sd_old[full] > 0.01 * exact.max())
    assert np.all(sd_new[umbra] == 0)
    # in the penumbra the variance is that of V alone (E^2 V (1 - V)); area sampling adds
    # the spread of its weights on top (sd estimates from 4096 paths: about 1 % each)
    assert np.all(sd_new <= 1.05 * sd_old)


def test_per_light_groups_follow_the_emitter_each_exact_sample_lands_on(tmp_path):
    """With exact sampling a pick of one exact emitter may sample another (the RectLight
    and the lamp quad of the every-light stage): each sample's light goes to the group of
    the emitter it landed on, and the groups still add up to B - E."""
    from test_kernels import _every_light_stage, _points

    from usdrad.trace.paths import trace_paths_numpy

    scene = read_stage(_every_light_stage(tmp_path))
    eng = Engine.build(scene, exact=True)
    em = eng.emitters
    assert len({int(em.group[e]) for e in em.poly_emitter}) == 2
    x, nrm, patch, streams, strat = _points(scene, 8)
    k = len(em.group_names)
    groups = np.zeros((x.shape[0], k, 3))
    b = trace_paths_numpy(eng, x, nrm, patch, streams, 1, strat, groups=groups)
    plain = trace_paths_numpy(eng, x, nrm, patch, streams, 1, strat)
    np.testing.assert_array_equal(b, plain)
    emit = eng.surface.at_points(patch, None, x)[1]
    np.testing.assert_allclose(groups.sum(1), b - emit, rtol=1e-12, atol=1e-12)
    # truncated at one bounce, each point's light comes from one emitter: the rect light's
    # and the lamp's groups both receive some, and only through exact samples
    mine = sorted({int(em.group[e]) for e in em.poly_emitter})
    for grp in mine:
        assert np.count_nonzero(groups[:, grp].max(1)) > 20, em.group_names[grp]
    # points above the rect light's plane (it faces down from y = 0.5) get none of its
    # light, however often a pick of it lands on the lamp for them
    rect = em.group_names.index("rect")
    above = x[:, 1] > 0.52
    assert above.sum() > 50 and np.all(groups[above, rect] == 0)
    assert np.count_nonzero(groups[above].sum(2)) > 20
    eng.close()
    # each group's light agrees with area sampling's (where the pick is the emitter), over
    # more paths of the same points
    reps = 24
    xx, nn, pp = (np.repeat(a, reps, 0) for a in (x, nrm, patch))
    keys = combine(np.repeat(streams, reps), np.tile(np.arange(reps, dtype=np.uint64),
                                                    len(streams)))
    means = []
    for on in (True, False):
        e = Engine.build(scene, exact=on)
        g = np.zeros((xx.shape[0], k, 3))
        trace_paths_numpy(e, xx, nn, pp, keys, 1, groups=g)
        e.close()
        lum = g @ np.array([0.2126, 0.7152, 0.0722])
        means.append((lum.mean(0), lum.std(0) / np.sqrt(lum.shape[0])))
    (a, sa), (b_, sb) = means
    for grp in mine:
        assert abs(a[grp] - b_[grp]) < Z * np.hypot(sa[grp], sb[grp]), (em.group_names[grp],
                                                                       a, b_)


def test_the_switch_is_a_bake_setting_the_layer_records_and_workers_receive():
    """``--exact-lights`` reaches the engine (the bake differs from the default one), the
    layer says so, a non-bool is refused, and a Dask recipe carries it."""
    import usdrad
    from usdrad import cli, distributed
    from usdrad.errors import UsdradError
    from usdrad.settings import BakeSettings

    stage = os.path.join(STAGES, "cornell_box.usda")
    args = cli.build_parser().parse_args(["bake", stage, "--exact-lights"])
    assert cli.bake_command.settings_from(args).exact_lights is True
    kw = dict(write=False, level=2, samples=16, seed=5, progress=False)
    on = usdrad.bake(stage, exact_lights=True, **kw)
    off = usdrad.bake(stage, **kw)
    assert on.provenance.get("exactLights") is True and "exactLights" not in off.provenance
    assert not np.array_equal(on.field.values, off.field.values)
    with pytest.raises(UsdradError, match="--exact-lights is a switch"):
        BakeSettings(exact_lights="yes")
    rec = distributed.recipe_for(stage, BakeSettings(exact_lights=True))
    assert rec.exact_lights and not distributed.recipe_for(stage).exact_lights
