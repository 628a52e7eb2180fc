"""Shadow rays and path vertices under UsdLux light and shadow linking.

A light's ``shadow`` row (:meth:`usdrad.trace.lights.Emitters._links`) says which prims block
it: a shadow ray towards a shadow-linked light steps through every hit on a prim outside that
set (the ray goes on from just past the hit) until it reaches a blocking prim or its end.
"""

from __future__ import annotations

import numpy as np

from .engine import Engine
from .lights import LightSample
from .offsets import spawn_distances

#: Most surfaces a linked shadow ray steps through before it counts as blocked.
MAX_PASSES = 64


def triangle_prims(engine: Engine, tri: np.ndarray) -> np.ndarray:
    """Prim index of each BVH triangle ``tri`` (k,): (k,) int64."""
    return engine.scene.prim[engine.tracer.patch[tri]].astype(np.int64)


def unshadowed(engine: Engine, origins: np.ndarray, ls: LightSample) -> np.ndarray:
    """Which next-event samples ``ls`` from ``origins`` (k, 3) reach their emitter: (k,) bool.

    Lights without a shadow link take the ordinary occlusion test."""
    em = engine.emitters
    if not em.linked or ls.rows.size == 0:
        return engine.unoccluded(origins, ls.direction, ls.dist)
    out = np.zeros(ls.rows.size, bool)
    plain = ~em.shadow_linked[ls.light]
    if np.any(plain):
        out[plain] = engine.unoccluded(origins[plain], ls.direction[plain], ls.dist[plain])
    rows = np.flatnonzero(~plain)
    if rows.size == 0:
        return out
    org = np.array(origins[rows], np.float64)
    d = ls.direction[rows]
    left = np.array(ls.dist[rows], np.float64)
    light = ls.light[rows]
    tracer = engine.tracer
    for _ in range(MAX_PASSES):
        tri, t, _, _ = engine.first_hits(org, d)
        clear = (tri < 0) | (t >= left)
        out[rows[clear]] = True
        go = ~clear
        if not np.any(go):
            return out
        blocks = em.shadow[light[go], triangle_prims(engine, tri[go])]
        keep = np.flatnonzero(go)[~blocks]       # passes through a prim that casts no shadow
        if keep.size == 0:
            return out
        # past the hit by its own ray offset, measured along the normal (mod. offsets)
        hit = tri[keep]
        g = tracer.normal[hit]
        cos = np.abs(np.einsum("ij,ij->i", d[keep], g))
        adv = t[keep] + spawn_distances(tracer.spawn, hit, g) / np.maximum(cos, 0.05)
        org = org[keep] + d[keep] * adv[:, None]
        left = left[keep] - adv
        d, light, rows = d[keep], light[keep], rows[keep]
        done = left <= 0
        out[rows[done]] = True
        if np.all(done):
            return out
        org, d, left, light, rows = org[~done], d[~done], left[~done], light[~done], rows[~done]
    return out
