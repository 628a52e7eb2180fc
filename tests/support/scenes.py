"""Test helpers that build scenes directly in numpy (no USD)."""

from __future__ import annotations

import numpy as np

from usdrad.scene import QUAD, TRI, PrimInfo, Scene

UNIT = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]


def patch_scene(patches) -> Scene:
    """A scene of ``(kind, corners)`` patches, each its own prim, face 0, group and points."""
    kind = np.array([k for k, _ in patches], np.int8)
    c = np.array([np.vstack([np.asarray(cc, float), np.asarray(cc, float)[2:3]])
                  if k == TRI else np.asarray(cc, float) for k, cc in patches])
    n = len(patches)
    pts = np.arange(4 * n).reshape(n, 4)
    pts[kind == TRI, 3] = -1
    return Scene(kind=kind, corners=c, corners_local=c, sign=np.ones(n),
                 albedo=np.full((n, 3), 0.5), emission=np.zeros((n, 3)),
                 prim=np.arange(n, dtype=np.int32), face=np.zeros(n, np.int32), points=pts,
                 fvert=pts.copy(), group=np.arange(n, dtype=np.int64),
                 prims=[PrimInfo(f"/World/p{i}") for i in range(n)])


def one_patch_scene(corners, kind=QUAD) -> Scene:
    """One patch (a quad's 4 or a triangle's 3 corners)."""
    return patch_scene([(kind, corners)])
