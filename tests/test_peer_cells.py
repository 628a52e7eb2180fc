"""benchmarks/peer.py's Cycles cells: the re-meshed walls and the texels are usdrad's cells.

The Cycles bake (``benchmarks/cycles_bake.py``, under a Python with bpy) bakes each measured
wall re-meshed as usdrad's element grid with UV = the patch (u, v), then peer.py averages
each element's texels. Checked here without bpy, on the Cornell box's walls at level 2: the
grid's faces are the elements (corner positions, UVs, front normals), and the texels of
each element are exactly the ones inside its (u, v) rectangle, each texel used once.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest
from support.stages import STAGES

from usdrad import mesh
from usdrad.usd.read import read_stage

PEER = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                    "benchmarks", "peer.py")


@pytest.fixture(scope="module")
def peer():
    spec = importlib.util.spec_from_file_location("peer_benchmark", PEER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def walls():
    scene = read_stage(os.path.join(STAGES, "cornell_box.usda"))
    names = [p.path.rsplit("/", 1)[-1] for p in scene.prims]
    patches = [int(np.flatnonzero(scene.prim == names.index(n))[0])
               for n in ("floor", "back_wall", "left_wall", "right_wall")]
    return scene, mesh.uniform(scene, 2, np.array(patches))


def test_grid_faces_are_the_elements(peer, walls):
    scene, el = walls
    for p in np.unique(el.patch):
        sub = el.take(np.flatnonzero(el.patch == p))
        points, faces, uv = peer.cell_grid(scene, sub)
        assert len(points) == 25 and faces.shape == (16, 4)     # 5 x 5 shared corners
        corner_uv = sub.uvi.astype(np.float64) / mesh.RES
        np.testing.assert_array_equal(uv, corner_uv)           # right-handed: order kept
        x, _, _ = mesh.surface_map(scene, sub.patch, corner_uv, local=True)
        np.testing.assert_allclose(points[faces], x, rtol=0, atol=1e-9)
        # the quad's winding gives usdrad's front normal
        q = points[faces]
        n = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 1])
        front = mesh.centroids(scene, sub).normal[:, 0]
        assert np.all(np.einsum("ij,ij->i", n, front) > 0)


def test_texels_are_each_cells_own(peer, walls):
    scene, el = walls
    pixels, res = 4, 4 << 2
    for p in np.unique(el.patch):
        sub = el.take(np.flatnonzero(el.patch == p))
        idx, w = peer.cell_texels(scene, sub, res, pixels)
        assert sorted(idx.ravel()) == list(range(res * res))    # every texel, once
        np.testing.assert_allclose(w.sum(1), 1.0)
        lo = sub.uvi[:, 0] * res // mesh.RES                      # element's first texel (u, v)
        col, row = idx % res, idx // res
        assert np.all((col >= lo[:, :1]) & (col < lo[:, :1] + pixels))
        assert np.all((row >= lo[:, 1:]) & (row < lo[:, 1:] + pixels))
        # an image holding each cell's index (B / pi) gives back pi x that index
        img = np.zeros((res * res, 3))
        img[idx] = np.arange(len(sub))[:, None, None]
        rows = np.arange(len(sub))
        got = peer.cycles_cell_means({"wall": img.reshape(res, res, 3)},
                                     {"wall": (rows, idx, w)})
        np.testing.assert_allclose(got, np.pi * rows[:, None] * np.ones(3))
