"""``--allocation neyman`` (the default of path-traced constant bakes): the budget is kept
exactly, the floor and the cap hold, dark elements keep their share, and the estimate is
unbiased against an exact answer over many seeds."""

from __future__ import annotations

import os

import numpy as np
import pytest
from support.analytic import lambert_irradiance
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import bases, mesh
from usdrad.bases import ElementField
from usdrad.methods import neyman, pathtrace
from usdrad.settings import BakeSettings

CORNELL = os.path.join(STAGES, "cornell_box.usda")


def _pilot(rng, k, p):
    lum = rng.uniform(0.05, 1.0, k)
    err = lum * rng.uniform(0.2, 1.8, k) / np.sqrt(p)   # lit: err < lum for p >= 4
    return lum, err


@pytest.mark.parametrize("seed", range(6))
def test_main_counts_keep_the_budget_floor_and_cap(seed):
    rng = np.random.default_rng(seed)
    k = 500
    n = rng.choice([32, 64, 256, 1000], k) if seed % 2 else np.full(k, 256)
    p = np.maximum(1, n // neyman.PILOT_DIVISOR)
    even = n - p
    lum, err = _pilot(rng, k, p)
    dark = rng.random(k) < 0.1
    lum[dark], err[dark] = 0.0, 0.0            # unlit: nothing reached them
    m = neyman.main_counts(even, lum, err, p)
    assert m.dtype == np.int64
    assert m.sum() == even.sum()
    np.testing.assert_array_equal(m[dark], even[dark])
    lit = ~dark
    assert np.all(m[lit] >= np.maximum(1, even[lit] // neyman.FLOOR_DIVISOR))
    assert np.all(m[lit] <= neyman.CAP * even[lit])
    # the allocation follows the relative spread: more samples where it is larger
    r = err * np.sqrt(p) / np.where(lum > 0, lum, 1)
    same = lit & (n == np.median(n))
    hi, lo = same & (r > np.quantile(r[same], 0.8)), same & (r < np.quantile(r[same], 0.2))
    assert m[hi].mean() > 2 * m[lo].mean()
    # and its counts are few distinct values, so the path tracer's chunks stay full
    if seed % 2 == 0:
        assert np.unique(m).size <= 4 * neyman.QUANTA


def test_one_sample_in_all_is_unlit_and_keeps_its_share():
    # one path in n: mean x / n, stderr x / n, relative error exactly 1 whatever n
    even, p = np.array([200, 200, 200]), np.array([24, 24, 24])
    lum = np.array([0.5, 0.5, 1.0 / 24])
    err = np.array([0.05, 0.01, 1.0 / 24])
    m = neyman.main_counts(even, lum, err, p)
    assert m[2] == 200 and m.sum() == 600 and m[0] > m[1]


def test_bake_spends_exactly_the_budget_and_records_it():
    e_seen = []
    settings = BakeSettings(level=3, samples=64, seed=3)
    import usdrad.methods as methods
    from usdrad.trace import Engine
    from usdrad.usd.read import read_stage

    scene = read_stage(CORNELL)
    engine = Engine.build(scene, 1)
    el = mesh.uniform(scene, 3, np.flatnonzero(np.isin(scene.prim, np.arange(len(scene.prims)))))

    def run(sub, counts, seed, chunk_paths=None, cluster_pilot_divisor=None):
        e_seen.append(np.broadcast_to(counts, (len(sub),)).copy())
        return pathtrace.sampled_field(engine, sub, None, bases.CONSTANT, counts, seed,
                                       chunk_paths=chunk_paths,
                                       cluster_pilot_divisor=cluster_pilot_divisor)

    fld, counts = neyman.estimate(run, engine, el, settings.samples, settings.seed)
    pilot, main = e_seen
    assert pilot.sum() + main.sum() == 64 * len(el) == counts.sum()
    assert np.all(pilot == 64 // neyman.PILOT_DIVISOR)
    assert main.min() >= (64 - 8) // neyman.FLOOR_DIVISOR and main.max() <= neyman.CAP * 56
    assert main.min() < 56 < main.max()
    assert fld.info["allocation"] == "neyman" and fld.info["neymanPilot"] == pilot.sum()
    # the same through the pipeline, default settings
    r = usdrad.bake(CORNELL, write=False, level=3, samples=64, seed=3, progress=False)
    assert r.provenance["allocation"] == "neyman" and "allocation" not in settings.provenance()
    np.testing.assert_array_equal(r.field.values, fld.values)
    assert methods.allocation.effective(settings, bases.CONSTANT) == "neyman"
    engine.close()


@pytest.mark.parametrize("kw", [dict(method="shoot"), dict(basis="bilinear"),
                                dict(target_error=0.1), dict(per_light=True),
                                dict(allocation="element")])
def test_where_it_does_not_apply_the_bake_is_the_even_one(kw):
    from usdrad.methods.allocation import effective

    settings = BakeSettings(**kw)
    assert effective(settings, bases.parse(settings.basis)) != "neyman"


def test_bit_identical_across_thread_counts():
    kw = dict(write=False, level=3, samples=64, seed=9, progress=False)
    a = usdrad.bake(CORNELL, threads=1, **kw)
    b = usdrad.bake(CORNELL, threads=2, **kw)
    assert a.field.info["allocation"] == "neyman"
    assert a.field.values.tobytes() == b.field.values.tobytes()
    assert a.field.stderr.tobytes() == b.field.stderr.tobytes()


def test_small_budgets_keep_the_even_split():
    a = usdrad.bake(CORNELL, write=False, level=2, samples=16, seed=1, progress=False)
    b = usdrad.bake(CORNELL, write=False, level=2, samples=16, seed=1, progress=False,
                    allocation="element")
    assert "allocation" not in a.field.info
    assert a.field.values.tobytes() == b.field.values.tobytes()


def test_unbiased_over_seeds_against_lambert(tmp_path):
    """A wall standing on an emitting black floor: B = 0.6 E, exact (Lambert's formula),
    and the relative spread per sample grows tenfold towards the shared edge, so the
    allocation moves samples. Over 12 seeds of 64 samples (a pilot of 8): every element's
    pooled mean within 4 sigma, and the mean relative deviation over all elements and seeds
    within 4 of its standard error. (A pooling of the pilot by the realised counts passes
    this too: its bias is too small to see here; the Bernoulli test below sees it.)"""
    floor = square(0, 0, 0, 1.0)
    wall = [(-0.5, 0, -0.5), (0.5, 0, -0.5), (0.5, 1, -0.5), (-0.5, 1, -0.5)]
    path = write_stage(tmp_path / "edge.usda", [
        dict(name="floor", faces=[floor], albedo=(0, 0, 0), emission=(1, 1, 1)),
        dict(name="wall", faces=[wall], albedo=(0.6, 0.6, 0.6))])
    vs, es = [], []
    for seed in range(12):
        r = usdrad.bake(path, write=False, level=3, samples=64, seed=100 + seed,
                        progress=False)
        assert r.field.info["allocation"] == "neyman"
        assert r.field.info["samplesMax"] >= 2 * r.field.info["samplesMin"]
        p = [i.path for i in r.scene.prims].index("/World/wall")
        rows = np.flatnonzero(r.scene.prim[r.elements.patch] == p)
        vs.append(r.field.values[rows, 0])
        es.append(r.field.stderr[rows, 0])
    s, el = r.scene, r.elements.take(rows)
    qp, qw, _, _ = mesh.quadrature(12)
    pts = mesh.evaluate(s, el, np.broadcast_to(qp, (len(el),) + qp.shape).copy())
    f = 0.6 * lambert_irradiance(pts.x.reshape(-1, 3), pts.normal.reshape(-1, 3),
                                 np.array(floor, float), 1.0).reshape(pts.jac.shape)
    ref = (f * pts.jac * qw).sum(1) / (pts.jac * qw).sum(1)
    v, e = np.array(vs), np.array(es)
    mean = v.mean(0)
    se = np.sqrt((e**2).sum(0)) / v.shape[0]
    z = (mean - ref) / se
    assert np.max(np.abs(z)) < 4.0, f"max |z| = {np.max(np.abs(z)):.2f}"
    rel, rel_se = (v - ref) / ref, e / ref
    zb = rel.sum() / np.sqrt((rel_se**2).sum())
    assert abs(zb) < 4.0, f"common relative bias z = {zb:.2f}"


def test_pooling_stays_unbiased_where_counts_follow_the_pilot():
    """40,000 synthetic elements whose samples are Bernoulli(q) (a path reaches the light or
    not: the spread a pilot misjudges most), q = 0.15 or 0.6, through the allocation and
    pooling of :func:`neyman.estimate` with 32 samples each (a pilot of 4). A low pilot
    means a high relative spread, more main samples and, if the pilot were weighted by the
    realised counts ``p / (p + m)``, less weight: +2.5 % on the q = 0.6 elements (z ~ 45).
    The fixed weight ``p / N`` keeps both kinds' means within 4 sigma of q."""
    k = 40000
    q = np.where(np.arange(k) % 2 == 0, 0.15, 0.6)
    zeros = np.zeros(k, np.int64)
    el = mesh.Elements(zeros, zeros, np.arange(k, dtype=np.int64), np.zeros((k, 2), np.int64))

    def run(sub, counts, seed, chunk_paths=None, cluster_pilot_divisor=None):
        rng = np.random.default_rng(seed % (1 << 63))
        counts = np.broadcast_to(counts, (len(sub),))
        s = rng.binomial(counts, q[sub.code])
        v = s / counts
        var = (s - s**2 / counts) / np.maximum(counts - 1, 1)
        return ElementField(np.repeat(v[:, None], 3, 1),
                            np.repeat(np.sqrt(var / counts)[:, None], 3, 1))

    vs = []
    for seed in range(4):
        fld, counts = neyman.estimate(run, None, el, 32, seed)
        assert counts.sum() == 32 * k
        vs.append(fld.values[:, 0])
    v = np.array(vs)
    for kind in (0, 1):
        x = v[:, kind::2]
        mu = q[kind]
        assert abs(x.mean() - mu) < 4 * x.std() / np.sqrt(x.size), (mu, x.mean())


def test_face_clusters_get_their_pilot_and_stay_exact(tmp_path):
    """A dense welded band of a sphere (faces far below the element size: face clusters)
    under a uniform dome: every outward face sees the dome alone, B = rho pi L exactly. Under
    the default allocation the clusters' own pilot runs (``CLUSTER_PILOT_DIVISOR``) and is
    thrown away: every cluster stays within 4 sigma and the rays stay the budget's."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, Vt

    seg, rings, rho = 192, 25, 0.5
    th = np.linspace(0.35 * np.pi, 0.65 * np.pi, rings)
    ph = np.linspace(0, 2 * np.pi, seg + 1)[:-1]
    pts = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                    np.broadcast_to(-np.cos(th)[:, None], (rings, seg))], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(seg), indexing="ij")
    i, j = i.ravel(), j.ravel()
    quads = np.stack([i * seg + j, i * seg + (j + 1) % seg, (i + 1) * seg + (j + 1) % seg,
                      (i + 1) * seg + j], 1)
    path = str(tmp_path / "band.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    m = UsdGeom.Mesh.Define(stage, "/World/band")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(quads)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.ravel().astype(np.int32)))
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateDisplayColorPrimvar().Set(Vt.Vec3fArray([Gf.Vec3f(rho, rho, rho)]))
    UsdLux.DomeLight.Define(stage, "/World/dome").CreateIntensityAttr(1.0)
    stage.GetRootLayer().Save()
    kw = dict(write=False, samples=32, seed=4, progress=False)
    a = usdrad.bake(path, **kw)
    b = usdrad.bake(path, allocation="element", **kw)
    assert a.elements.cluster is not None
    assert len(np.unique(a.elements.cluster)) < len(quads) / 4
    assert a.provenance["allocation"] == "neyman"
    assert not np.array_equal(a.field.values, b.field.values)    # the pilot moved samples
    r = mesh.clusters.value_rows(a.elements, a.field)
    z = np.abs(a.field.values[r] - rho * np.pi) / a.field.stderr[r]
    assert np.all(np.isfinite(z)) and z.max() < 4.0, z.max()
    assert abs(a.rays / b.rays - 1) < 0.1, (a.rays, b.rays)
