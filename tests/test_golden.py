"""Golden primvars: bakes of the bundled stages against stored baseline layers.

Baselines live in ``tests/baseline/<stage>.radiosity.usda``. Regenerate them (after a
deliberate change of the estimator) with::

    python -m pytest tests/test_golden.py --generate-ref

A bake matches its baseline when every coefficient differs by less than 4.5 combined
standard errors ``sqrt(se_new^2 + se_old^2)`` (a z-test per element and channel), and the
mean difference over each prim lies within 4 standard errors of that mean.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from support.stages import STAGES

import usdrad

BASELINE = os.path.join(os.path.dirname(__file__), "baseline")
CASES = [
    ("cornell_box", "constant", 2),
    ("cornell_box_rectlight", "constant", 2),
    ("furnace", "constant", 1),
    ("furnace_095", "constant", 1),
    ("howell_box", "bilinear", 1),
    ("shadow_edge", "bilinear", 3),
    ("instanced", "constant", 1),
    ("concave_corner", "constant", 2),
    ("light_leak", "constant", 2),
    ("tiny_surface", "constant", 2),
]


def test_every_bundled_stage_has_a_golden_case():
    stages = sorted(f[:-5] for f in os.listdir(STAGES)
                    if f.endswith(".usda") and ".radiosity" not in f)
    assert sorted(c[0] for c in CASES) == stages


def read_primvars(path):
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    out = {}

    def visit(spec):
        if "primvars:radiosity" in spec.attributes:
            out[str(spec.path)] = (np.array(spec.attributes["primvars:radiosity"].default),
                                   np.array(spec.attributes["primvars:radiosity:stderr"].default))
        for child in spec.nameChildren:
            visit(child)

    for root in layer.rootPrims:
        visit(root)
    return out


#: Bakes of ``--method auto`` large enough that it shoots and mixes:
#: (stage, basis, level, samples); baselines ``<stage>.auto.radiosity.usda``.
AUTO_CASES = [
    ("cornell_box", "constant", 3, 256),
    ("cornell_box_rectlight", "constant", 3, 256),
]


@pytest.mark.parametrize("stage,basis,level", CASES)
def test_bake_matches_baseline(tmp_path, generate_ref, stage, basis, level):
    _check_golden(tmp_path, generate_ref, stage, "", method="pathtrace", basis=basis,
                  level=level, samples=64)


@pytest.mark.parametrize("stage,basis,level,samples", AUTO_CASES)
def test_auto_method_matches_baseline(tmp_path, generate_ref, stage, basis, level, samples):
    """auto mixes shooting and path tracing here (recorded in the layer)."""
    _check_golden(tmp_path, generate_ref, stage, ".auto", method="auto", basis=basis,
                  level=level, samples=samples)
    from pxr import Sdf

    data = Sdf.Layer.FindOrOpen(os.path.join(BASELINE, f"{stage}.auto.radiosity.usda")
                                ).customLayerData["usdrad"]
    assert data["method"] == "auto" and data["autoChoice"].startswith("shoot")


def _check_golden(tmp_path, generate_ref, stage, tag, **settings):
    src = shutil.copy(f"{STAGES}/{stage}.usda", tmp_path / f"{stage}.usda")
    out = tmp_path / f"{stage}.radiosity.usda"
    usdrad.bake(str(src), str(out), seed=0, progress=False, validate=False, **settings)
    ref_path = os.path.join(BASELINE, f"{stage}{tag}.radiosity.usda")
    if generate_ref:
        shutil.copy(out, ref_path)
        pytest.skip("baseline regenerated")
    assert os.path.exists(ref_path), "no baseline: run pytest tests/test_golden.py --generate-ref"
    new, old = read_primvars(out), read_primvars(ref_path)
    _compare(new, old)


def _compare(new, old):
    assert sorted(new) == sorted(old)
    for path in new:
        (a, sa), (b, sb) = new[path], old[path]
        assert a.shape == b.shape, path
        se = np.sqrt(sa.astype(float) ** 2 + sb.astype(float) ** 2)
        diff = a.astype(float) - b.astype(float)
        zero = se == 0
        assert np.all(np.abs(diff[zero]) < 1e-6), path  # exact values (black, pure emission)
        assert np.all(np.abs(diff[~zero]) < 4.5 * se[~zero]), path
        assert abs(diff.mean()) <= 4 * np.sqrt((se**2).sum()) / diff.size + 1e-6, path
