"""Hangs: a 100,000-corner n-gon used to stop the reader for hours (pure-Python ear
clipping, O(n^2): 1,000 corners 4.5 s, 4,000 corners 35.6 s). Convex polygons are now cut
by halving their corner ring and others by earcut (C++), so big faces read in well under a
second; concave and self-intersecting (bow-tie) faces are still covered exactly where they
face the normal. Each big case runs in a child process with a time limit, so a regression
fails instead of hanging the suite."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SUPPORT = os.path.join(os.path.dirname(os.path.abspath(__file__)))


def _polygon_area(pts2):
    x, y = pts2[:, 0], pts2[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@pytest.mark.parametrize("shape,n", [("circle", 100_000), ("wavy", 20_000)])
@pytest.mark.slow
def test_a_big_ngon_reads_in_bounded_time(tmp_path, shape, n):
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {SUPPORT!r})
        import numpy as np
        from support.stages import write_stage
        from usdrad import mesh
        from usdrad.usd.read import read_stage
        t = np.linspace(0, 2 * np.pi, {n}, endpoint=False)
        r = 1 + (0.3 * np.sin(7 * t) if {shape!r} == "wavy" else 0 * t)
        face = [(float(a), 0.0, float(b)) for a, b in zip(r * np.cos(t), -r * np.sin(t))]
        lamp = [(-0.2, 2, 0.2), (0.2, 2, 0.2), (0.2, 2, -0.2), (-0.2, 2, -0.2)][::-1]
        path = write_stage({str(tmp_path / 'ngon.usda')!r}, [
            dict(name="disc", faces=[face], albedo=(0.5, 0.5, 0.5)),
            dict(name="lamp", faces=[lamp], albedo=(0, 0, 0), emission=(1, 1, 1))])
        t0 = time.perf_counter()
        s = read_stage(path)
        took = time.perf_counter() - t0
        disc = s.prim == 0
        area = mesh.areas(s, mesh.roots(s).take(np.flatnonzero(disc))).sum()
        want = 0.5 * abs(np.sum(r * np.cos(t) * np.roll(r * np.sin(t), -1)
                                - r * np.sin(t) * np.roll(r * np.cos(t), -1)))
        print(int(disc.sum()), area / want, took)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    tris, ratio, took = r.stdout.split()
    # the ring's corners are stored as float32, so the halving triangulation's last slivers
    # are convex only to rounding: folds against the winding are dropped, and the slivers
    # kept (faces are judged degenerate by their own angles, not the prim's extent) overlap
    # by about 1e-8 of the area; covering twice would be a share of 1e-5 or more
    assert 0 < int(tris) <= n - 2
    assert abs(float(ratio) - 1) < 5e-8          # covered once
    assert float(took) < 30


def test_concave_polygons_are_covered_exactly():
    from usdrad.usd.polygons import triangulate

    # an L shape and a comb, counter-clockwise in the x-z plane seen from +y
    comb = [(0, 0), (5, 0), (5, 3), (4, 3), (4, 1), (3, 1), (3, 3), (2, 3), (2, 1), (1, 1),
            (1, 3), (0, 3)]
    for poly in ([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], comb):
        p2 = np.array(poly, float)
        pw = np.stack([p2[:, 0], np.zeros(len(p2)), -p2[:, 1]], 1)
        t = triangulate(pw)
        assert len(t) == len(poly) - 2
        a = pw[t]
        cross = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
        assert np.all(cross[:, 1] > 0)              # every triangle faces the polygon's way
        assert 0.5 * cross[:, 1].sum() == pytest.approx(_polygon_area(p2))


def test_a_bow_tie_is_clipped_as_before():
    """Self-intersecting faces keep the ear clipping they always had: only ears wound like the
    normal are cut. (0,0) (4,0) (0,1) (1,1): the edges cross at (0.8, 0.8); one ear of area 2
    faces the normal and holds no other corner, the clockwise lobe is never cut."""
    from usdrad.usd.polygons import triangulate

    p2 = np.array([(0, 0), (4, 0), (0, 1), (1, 1)], float)
    pw = np.stack([p2[:, 0], np.zeros(4), -p2[:, 1]], 1)
    t = triangulate(pw)
    a = pw[t]
    assert np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])[:, 1].tolist() == [4.0]
    # the symmetric bow-tie has no net normal: nothing to bake, as before
    sym = np.array([(0, 0, 0), (1, 0, -1), (1, 0, 0), (0, 0, -1)], float)
    assert triangulate(sym).shape == (0, 3)
