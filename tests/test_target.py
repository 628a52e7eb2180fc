"""Baking to a noise target: rounds until every element's relative standard error meets it,
the limits that stop them, and the settings' checks."""

from __future__ import annotations

import numpy as np
import pytest
from support.stages import STAGES

import usdrad
from usdrad.color import LUMA
from usdrad.errors import UsdradError
from usdrad.methods.rounds import ElementEstimate
from usdrad.settings import BakeSettings

CORNELL = f"{STAGES}/cornell_box.usda"


def _rel(r):
    lum, err = r.field.values @ LUMA, r.field.stderr @ LUMA
    return np.where(lum > 0, err / np.where(lum > 0, lum, 1), np.where(err > 0, np.inf, 0))


@pytest.mark.parametrize("method", ["pathtrace", "shoot", "auto"])
def test_every_element_meets_the_target(method):
    r = usdrad.bake(CORNELL, write=False, method=method, level=1, samples=16, seed=2,
                    target_error=0.1, progress=False)
    rel = _rel(r)
    met, total = r.target_met()
    assert total == rel.size and met == np.sum(rel <= 0.1)
    assert met == total and r.provenance.get("targetRounds", 0) >= 1
    assert r.provenance.get("targetRounds", 0) < 20
    assert "target 10 % met by" in r.summary()


def test_a_time_limit_stops_the_rounds():
    r = usdrad.bake(CORNELL, write=False, method="pathtrace", level=2, samples=4, seed=3,
                    target_error=0.001, time_limit=0.5, progress=False)
    met, total = r.target_met()
    assert met < total   # 0.1 % is out of reach in half a second
    assert r.seconds < 30


def test_max_samples_caps_each_element():
    r = usdrad.bake(CORNELL, write=False, method="pathtrace", level=1, samples=8, seed=4,
                    target_error=0.001, max_samples=64, progress=False)
    met, total = r.target_met()
    assert met < total


@pytest.mark.parametrize("kw,msg", [
    (dict(target_error=0.0), "target-error"), (dict(target_error=1.5), "target-error"),
    (dict(time_limit=5.0), "give a target"), (dict(max_samples=512), "give a target"),
    (dict(target_error=0.01, method="galerkin"), "works with --method"),
    (dict(target_error=0.01, max_samples=8), "below --samples"),
    (dict(target_error=0.01, time_limit=-1.0), "time-limit"),
])
def test_settings_are_checked(kw, msg):
    with pytest.raises(UsdradError, match=msg):
        BakeSettings(**kw)


@pytest.mark.slow
def test_target_with_a_vertex_basis_needs_shooting():
    with pytest.raises(UsdradError, match="constant or haar"):
        usdrad.bake(CORNELL, write=False, method="pathtrace", basis="bilinear", level=1,
                    samples=8, target_error=0.05, progress=False)
    r = usdrad.bake(CORNELL, write=False, method="shoot", basis="bilinear", level=1,
                    samples=64, target_error=0.2, time_limit=3.0, seed=5, progress=False)
    assert np.all(np.isfinite(r.field.values)) and r.provenance["targetRounds"] >= 1


def test_the_layer_records_the_target_and_the_phases(tmp_path):
    from pxr import Sdf

    out = tmp_path / "t.usda"
    usdrad.bake(CORNELL, str(out), method="pathtrace", level=1, samples=16, seed=6,
                target_error=0.05, progress=False)
    d = Sdf.Layer.FindOrOpen(str(out)).customLayerData["usdrad"]
    assert d["targetError"] == 0.05 and d["targetMet"] == d["targetValues"]
    assert {"read", "plan", "bvh", "mesh", "estimate"} <= set(d["phaseSeconds"])


def test_unnamed_output_of_a_big_bake_is_crate(tmp_path, monkeypatch):
    import importlib
    import shutil

    bake_module = importlib.import_module("usdrad.bake")

    src = shutil.copy(CORNELL, tmp_path / "box.usda")
    monkeypatch.setattr(bake_module, "USDC_ELEMENTS", 50)
    r = usdrad.bake(str(src), method="pathtrace", level=1, samples=4, progress=False,
                    validate=False)
    assert r.output.endswith(".radiosity.usdc")
    assert open(r.output, "rb").read(8) == b"PXR-USDC"
    r = usdrad.bake(str(src), method="pathtrace", level=0, samples=4, progress=False,
                    validate=False)
    assert r.output.endswith(".radiosity.usda")


def test_pooling_a_one_sample_round_keeps_the_spread_finite():
    """A round of one sample per element (no error of its own: inf) pools into the variance
    of all the samples together, exactly as if they had been drawn in one go."""
    rng = np.random.default_rng(8)
    first, extra = rng.random((3, 5, 3)), rng.random((1, 5, 3))
    est = ElementEstimate(first.mean(0), first.std(0, ddof=1) / np.sqrt(3), np.full(5, 3.0))
    est.pool(np.arange(5), ElementEstimate(extra[0], np.full((5, 3), np.inf), np.ones(5)))
    both = np.concatenate([first, extra])
    np.testing.assert_allclose(est.mean, both.mean(0), rtol=1e-12)
    np.testing.assert_allclose(est.stderr, both.std(0, ddof=1) / 2.0, rtol=1e-12)
    assert np.array_equal(est.n, np.full(5, 4.0))
