"""The reader's memory measures keep what it builds: joins, key dtypes, the texture images
let go (issue 22; the figures are in docs/performance.md, "Memory of the read")."""

from __future__ import annotations

import numpy as np
import pytest

from usdrad.scene import QUAD, TRI
from usdrad.texture import build_table, default_binding_row
from usdrad.usd.mesh_prims import _join, default_keys, release_free_memory


@pytest.mark.parametrize("dtype", [np.float64, np.int32, np.int8])
def test_join_is_concatenate_and_empties_its_list(dtype):
    rng = np.random.default_rng(2)
    parts = [rng.normal(size=(n, 4, 3)) * 50 for n in (3, 0, 7, 1)]
    want = np.concatenate(parts).astype(dtype)
    got = _join(parts, (0, 4, 3), dtype)
    assert got.dtype == dtype and parts == []
    np.testing.assert_array_equal(got, want)
    assert _join([], (0, 4, 3), dtype).shape == (0, 4, 3)
    release_free_memory()    # callable everywhere (a no-op without glibc)


def test_int32_default_keys_equal_the_int64_ones():
    rng = np.random.default_rng(4)
    kind = np.where(rng.random(50) < 0.5, QUAD, TRI).astype(np.int8)
    points = rng.integers(0, 10**6, (50, 4))
    c64, e64 = default_keys(kind, points)
    c32, e32 = default_keys(kind, points, np.int32)
    assert c32.dtype == e32.dtype == np.int32 and c64.dtype == np.int64
    np.testing.assert_array_equal(c32, c64)
    np.testing.assert_array_equal(e32, e64)
    assert np.all(e64[kind == TRI, 2, 1] == points[kind == TRI, 0])   # a triangle's third edge


def test_build_table_lets_each_image_go():
    imgs = [np.full((4, 6, 4), k, np.float32) for k in (1, 2)]
    bi, bf = default_binding_row()
    bi[0] = 1
    t = build_table(imgs, ["a", "b"], bi[None], bf[None], np.zeros((0, 2), np.int64), ["t"])
    assert imgs == [None, None]
    np.testing.assert_array_equal(t.image_level(1, 0), 2.0)
    np.testing.assert_array_equal(t.lookup(np.zeros(1, np.int64), np.array([[0.3, 0.6]])), 2.0)
