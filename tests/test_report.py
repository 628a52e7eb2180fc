"""usdrad report: projection of the reference, error measures, slopes, the sweep, files."""

from __future__ import annotations

import csv
import os
import shutil

import numpy as np
import pytest
from support.scenes import one_patch_scene
from support.stages import STAGES

from usdrad import UsdradError, bases, mesh, report
from usdrad.bases import transfer
from usdrad.cli import main
from usdrad.scene import TRI

QUAD_CORNERS = [(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)]


def _reference(scene, level, fld_fn, interpolation="uniform"):
    el = mesh.uniform(scene, level)
    vt = mesh.vertices(scene, el)
    if interpolation == "uniform":
        x = mesh.centroids(scene, el).uv[:, 0]
    else:
        x = mesh.vertex_points(scene, el, vt).uv[:, 0]
    v = fld_fn(x[:, 0], x[:, 1])
    vals = np.stack([v, 2 * v, 3 * v], 1)
    return report.Reference(scene, el, vt, bases.nodal_field(vals, 0 * vals, interpolation),
                            "test", {})


@pytest.mark.parametrize("kind", ["quad", "tri"])
def test_constant_projection_is_the_area_average_of_the_children(kind):
    if kind == "quad":
        scene = one_patch_scene(QUAD_CORNERS)
    else:
        scene = one_patch_scene([(0, 0, 0), (2, 0, 0), (0, 1, 0)], TRI)
    ref = _reference(scene, 3, lambda u, v: 1 + u + 10 * v * v)
    coarse = mesh.uniform(scene, 1)
    cvt = mesh.vertices(scene, coarse)
    tr = transfer.transfer(ref, coarse)
    got = transfer.project_reference(ref, tr, coarse, cvt, "constant").values
    anc = transfer.ancestors(ref.elements, coarse)
    area = mesh.areas(scene, ref.elements)
    want = np.stack([np.bincount(anc, area * ref.field.values[:, c]) / np.bincount(anc, area)
                     for c in range(3)], 1)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_bilinear_projection_reproduces_a_bilinear_reference():
    scene = one_patch_scene(QUAD_CORNERS)

    def f(u, v):
        return 1.0 + 2.0 * u - 0.5 * v + 3.0 * u * v

    ref = _reference(scene, 3, f, "vertex")
    coarse = mesh.uniform(scene, 1)
    cvt = mesh.vertices(scene, coarse)
    tr = transfer.transfer(ref, coarse)
    got = transfer.project_reference(ref, tr, coarse, cvt, "bilinear").values
    uv = mesh.vertex_points(scene, coarse, cvt).uv[:, 0]
    np.testing.assert_allclose(got[:, 0], f(uv[:, 0], uv[:, 1]), rtol=1e-9)
    np.testing.assert_allclose(got[:, 2], 3 * f(uv[:, 0], uv[:, 1]), rtol=1e-9)
    # and its L2 distance to the reference field is zero
    num, den = report.l2_error(ref, tr, coarse, cvt, bases.VertexField(got, 0 * got))
    assert num < 1e-20 * den


def test_a_finer_target_than_the_reference_is_refused():
    scene = one_patch_scene(QUAD_CORNERS)
    ref = _reference(scene, 1, lambda u, v: 1 + u)
    with pytest.raises(UsdradError, match="coarser than the bake"):
        transfer.ancestors(ref.elements, mesh.uniform(scene, 2))


def test_coefficient_errors_exact_cases():
    ref = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [1e-9, 1e-9, 1e-9], [4.0, 4.0, 4.0]])
    vals = ref * np.array([1.1, 0.9, 100.0, 1.1])[:, None]
    se = 0.05 * ref
    got = report.coefficient_errors(vals, se, ref)
    # the near-black coefficient is left out; the others are 10 % off
    assert got["rms"] == pytest.approx(0.1, rel=1e-12)
    assert got["max"] == pytest.approx(0.1, rel=1e-12)
    assert got["stderr"] == pytest.approx(0.05, rel=1e-12)
    assert got["z"] == pytest.approx(2.0, rel=1e-12)


def test_slopes_of_exact_power_laws():
    s = np.array([16, 64, 256])
    assert report.fit_slope(s, 3.0 * s**-0.5) == pytest.approx(-0.5, abs=1e-12)
    assert np.isnan(report.fit_slope([16, 16], [1.0, 2.0]))
    g = [(s, 2.0 * s**-0.4), (s, 9.0 * s**-0.6)]
    assert report.pooled_slope(g) == pytest.approx(-0.5, abs=1e-12)


def test_reference_settings_beat_the_finest_point_by_the_factor():
    level, samples = report.reference_settings([1, 2, 3], [16, 64, 256])
    assert level == 4
    assert samples * 4 ** (level - 3) == report.REF_FACTOR * 256
    with pytest.raises(UsdradError, match="coarser"):
        report.reference_settings([1, 3], [16], level=2)


# --------------------------------------------------------------------------- sweeps

@pytest.fixture(scope="module")
def small_report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    src = str(shutil.copy(f"{STAGES}/cornell_box.usda", d / "cornell_box.usda"))
    saved = str(d / "ref.usda")
    rep = report.sweep(src, ["pathtrace", "no-such-method"], ["constant", "bilinear"], [1],
                       [16, 64, 256], save_reference=saved, progress=False)
    return src, saved, rep


def test_sweep_rows_and_skips(small_report):
    _, _, rep = small_report
    ok = [r for r in rep.rows if r.ok]
    skipped = [r for r in rep.rows if not r.ok]
    assert len(ok) == 6 and len(skipped) == 6
    assert all("unknown method" in r.status for r in skipped)
    for r in ok:
        assert r.elements == 76 and r.rays > 0 and r.seconds > 0
        assert r.compared == "projection"
        assert r.efficiency == pytest.approx(1 / (r.rms**2 * r.seconds))
    text = report.table(rep)
    assert "no-such-method / constant: skipped" in text
    assert "level 2, 2048 samples/element" in rep.reference.description


def test_path_traced_error_falls_like_one_over_root_samples(small_report):
    """Plain Monte Carlo: the slope of log RMS error against log samples is about -1/2.

    With 76 elements the RMS error of one sweep point is itself uncertain by roughly
    1/sqrt(2 * 76) ~ 8 %, more with the heavy tails of dark elements at 16 samples: over
    seeds 0-3 the fitted slopes spread by about 0.06 around -0.53, and the band is three
    times that. A biased estimator (flattening) or a noisy reference would leave it.
    """
    _, _, rep = small_report
    for (m, b, _), group in rep.groups().items():
        if m != "pathtrace":
            continue
        assert -0.7 < group[0].slope < -0.35, (b, group[0].slope)
        rms = [r.rms for r in group]
        assert rms[0] > rms[1] > rms[2]
    # the reported standard errors are honest once the samples are not few
    best = [r for r in rep.rows if r.ok and r.samples == 256]
    assert all(0.7 < r.z < 1.5 for r in best), [r.z for r in best]


def test_a_saved_reference_gives_the_same_errors(small_report):
    src, saved, rep = small_report
    again = report.sweep(src, ["pathtrace"], ["constant"], [1], [16, 64], reference=saved,
                         progress=False)
    first = {(r.basis, r.samples): r for r in rep.rows if r.ok}
    for r in again.rows:
        want = first[(r.basis, r.samples)]
        assert r.rms == pytest.approx(want.rms, rel=1e-4)    # float32 in the layer
        assert r.l2 == pytest.approx(want.l2, rel=1e-4)
    assert os.path.basename(saved) in again.reference.description


def test_files(tmp_path, small_report):
    _, _, rep = small_report
    c, m, p = (str(tmp_path / n) for n in ("r.csv", "r.md", "r.png"))
    report.write_csv(rep, c)
    report.write_chart(rep, p)
    report.write_markdown(rep, m, p)
    rows = list(csv.DictReader(open(c)))
    assert len(rows) == len(rep.rows)
    assert float(rows[0]["rms"]) == pytest.approx(rep.rows[0].rms)
    md = open(m).read()
    assert md.count("\n| pathtrace |") == 6 and "![" in md and "reference:" in md
    assert os.path.getsize(p) > 10_000


def test_cli_report(tmp_path, capsys):
    src = str(shutil.copy(f"{STAGES}/furnace.usda", tmp_path / "furnace.usda"))
    assert main(["report", src, "--levels", "0", "1", "--samples", "4,16",
                 "--bases", "constant", "--reference-samples", "64", "--no-progress"]) == 0
    out = capsys.readouterr()
    assert "RMS rel err" in out.out and "slope pathtrace" in out.out
    for ext in ("csv", "md", "png"):
        assert os.path.exists(str(tmp_path / f"furnace.report.{ext}"))
    assert main(["report", src, "--samples", "x"]) == 2
    assert "--samples takes integers" in capsys.readouterr().err
    assert main(["report", src, "--levels", "0", "--samples", "4", "--no-files",
                 "--reference", str(tmp_path / "nope.usda")]) == 2
