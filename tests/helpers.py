"""Test helpers that build scenes directly in numpy (no USD)."""

from __future__ import annotations

import numpy as np

from usdrad.scene import QUAD, TRI, PrimInfo, Scene

UNIT = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]


def one_patch_scene(corners, kind=QUAD):
    c = np.asarray(corners, float)
    if kind == TRI:
        c = np.vstack([c, c[2:3]])
    n = 1
    pts = np.array([[0, 1, 2, 3 if kind == QUAD else -1]])
    return Scene(kind=np.array([kind], np.int8), corners=c[None], corners_local=c[None],
                 sign=np.ones(n), albedo=np.full((n, 3), 0.5), emission=np.zeros((n, 3)),
                 prim=np.zeros(n, np.int32), face=np.zeros(n, np.int32), points=pts,
                 fvert=pts.copy(), group=np.zeros(n, np.int64), prims=[PrimInfo("/p", 1)])
