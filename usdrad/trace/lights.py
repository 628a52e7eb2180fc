"""Emitters: sampling of every emitter for next-event estimation.

Emissive patches are sampled by area over their BVH triangles (so the pdf of a point that a
bounce ray hits is known exactly, for multiple importance sampling); rect and disk lights by
area; sphere lights by the solid angle of their visible cone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..color import LUMA
from ..errors import UsdradError
from ..sampling import concentric_disk, cos_sin_2pi, dot3, orthonormal_frame
from ..scene import DiskLight, DistantLight, DomeLight, RectLight, Scene, SphereLight
from .dome import DomeMap, dome_lookup, dome_sample
from .offsets import end_distances
from .polygon import exact_samples, polygon_rows
from .shaping import power_factor, shape_factors
from .shaping import tables as shaping_tables
from .surface import TEX_EMISSION


@dataclass
class LightSample:
    """Next-event samples that need a shadow ray (the others contribute nothing).

    Attributes
    ----------
    rows : (k,) int64   which of the query points each sample belongs to
    direction : (k, 3)   unit direction of the shadow ray (to the emitter point)
    dist : (k,)   length of the shadow ray (it ends just in front of the emitter,
        :mod:`usdrad.trace.offsets`)
    weight : (k, 3)   radiosity contribution per unit throughput if unoccluded
    """

    rows: np.ndarray
    direction: np.ndarray
    dist: np.ndarray
    weight: np.ndarray
    #: (k,) int64 each sample's emitter (selection order), where the emitters are linked
    light: np.ndarray | None = None
    #: (k,) int64 the emitter each sample landed on, where that is not always the picked one
    #: (``sample(exact=True)``: a pick of any exact emitter samples them all)
    source: np.ndarray | None = None

    @staticmethod
    def none() -> LightSample:
        return LightSample(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))


#: Most emitters whose unoccluded light a path's first vertex adds exactly (each costs a
#: polygon evaluation per vertex, about as much as a few shadow-ray set-ups).
MAX_EXACT = 16


class Emitters:
    """All emitters of a scene as one power-weighted distribution.

    Parameters
    ----------
    scene : Scene
    tri_vertices : (T, 3, 3), tri_patch : (T,), tri_normal : (T, 3), tri_area : (T,)
        The tracer's triangles; those of emissive patches become area emitters.
    floor : float
        The smallest ray offset: shadow rays stop short of the emitter by the offset at the
        light's point (:mod:`usdrad.trace.offsets`).
    """

    def __init__(self, scene: Scene, tri_vertices, tri_patch, tri_normal, tri_area, floor,
                 surface=None, exact: bool = False):
        self.floor = floor
        #: add the unoccluded light of planar emitters exactly (:meth:`_exact`)
        self.use_exact = exact
        self.surface = surface
        e = scene.emission[tri_patch]
        textured = np.zeros(tri_patch.shape[0], bool)
        if surface is not None and surface.textured:
            textured = (surface.tri_tex & TEX_EMISSION) > 0
            if np.any(textured):
                e = e.copy()
                e[textured] = self._triangle_means(surface, np.flatnonzero(textured))
        self.tri_textured = textured
        emissive = np.flatnonzero((e.max(axis=1) > 0) & (tri_area > 0))
        self.tri = emissive
        self.tri_v = tri_vertices[emissive]
        self.tri_n = tri_normal[emissive]
        self.tri_area = tri_area[emissive]
        self.tri_inv_area = 1.0 / np.maximum(self.tri_area, 1e-300)
        self.tri_v0 = self.tri_v[:, 0]
        self.tri_e1 = self.tri_v[:, 1] - self.tri_v[:, 0]
        self.tri_e2 = self.tri_v[:, 2] - self.tri_v[:, 0]
        self.tri_rad = e[emissive] / np.pi
        lights = scene.lights
        self.rect = [lt for lt in lights if isinstance(lt, RectLight)]
        self.disk = [lt for lt in lights if isinstance(lt, DiskLight)]
        self.sphere = [lt for lt in lights if isinstance(lt, SphereLight)]
        self.distant = [lt for lt in lights if isinstance(lt, DistantLight)]
        #: radiance (3,) seen by every ray that leaves the scene (sum of constant dome lights)
        self.env = sum((lt.radiance for lt in lights
                        if isinstance(lt, DomeLight) and not lt.textured), np.zeros(3))
        self.dome = DomeMap(self._textured_dome(lights, scene))
        power = [LUMA @ self.tri_rad.T * self.tri_area if emissive.size else np.zeros(0)]
        for group in (self.rect, self.disk, self.sphere):
            # shaped lights: the power their cone and focus leave (ShapingAPI)
            power.append(np.array([max(float(LUMA @ (lt.radiance * power_factor(
                lt.shaping, isinstance(lt, SphereLight), lt.ies))), 0.0) * lt.area
                for lt in group]))
        # a distant light's share: the power it sends through the scene's bounding disk
        disk = np.pi * (0.5 * scene.diagonal) ** 2
        power.append(np.array([max(float(LUMA @ lt.radiance), 0.0) * lt.solid_angle * disk
                               for lt in self.distant]))
        # a textured dome's share likewise: the int L dw it samples through the bounding disk
        power.append(np.array([self.dome.sampled * disk]
                              if self.dome.active else [], dtype=np.float64))
        self.far = 10.0 * scene.diagonal
        self.type_count = [emissive.size, len(self.rect), len(self.disk), len(self.sphere),
                           len(self.distant), int(self.dome.active)]
        p = np.concatenate(power)
        self.count = int(p.size)
        total = p.sum()
        self.prob = p / total if total > 0 else p
        self.cdf = np.cumsum(self.prob)
        if self.count:
            self.cdf[-1] = 1.0
        # Selection probability over area of every BVH triangle, for MIS at bounce hits.
        self.sel_over_area = np.zeros(tri_patch.shape[0])
        if emissive.size:
            self.sel_over_area[emissive] = self.prob[: emissive.size] / self.tri_area
        self._stack()
        self._links(scene)
        analytic = self.rect + self.disk + self.sphere
        shaped = [lt.shaping for lt in analytic]
        #: whether any light is shaped, and the kernels' ``(table, grids)`` (selection order)
        self.shaped = any(r is not None for r in shaped)
        rest = [None] * (self.count - emissive.size - len(shaped))
        self.shape = shaping_tables([None] * emissive.size + shaped + rest,
                                    [None] * emissive.size + [lt.ies for lt in analytic]
                                    + rest)
        self._groups(scene)
        self._exact()

    def _exact(self) -> None:
        """The planar emitters of uniform radiance that next-event estimation samples in
        proportion to their exact unoccluded light (:mod:`usdrad.trace.polygon`):
        untextured emissive triangles and unshaped, unlinked RectLights (two triangles each),
        at most :data:`MAX_EXACT` triangles in all (more: none, and sampling stays by area).
        ``exact`` (C,) bool per emitter (selection order); ``poly`` (Q, 20) their triangles;
        ``poly_emitter`` (Q,) int64 each triangle's emitter; ``exact_prob`` the selection
        probability they share (a pick of any of them samples them all)."""
        c = self.count
        exact = np.zeros(c, bool)
        nt, nr = self.type_count[0], len(self.rect)
        if c and not self.empty and self.use_exact:
            exact[:nt] = ~self.tri_textured[self.tri]
            exact[nt:nt + nr] = [lt.shaping is None and lt.ies is None for lt in self.rect]
            if self.linked:   # linked lights keep their own sampling
                exact[nt:nt + nr] &= (np.all(self.lit[nt:nt + nr], axis=1)
                                      & np.all(self.shadow[nt:nt + nr], axis=1))
            exact &= self.prob > 0
        tri = np.flatnonzero(exact[:nt])
        rect = np.flatnonzero(exact[nt:nt + nr])
        if tri.size + 2 * rect.size > MAX_EXACT:
            exact[:] = False
            tri, rect = tri[:0], rect[:0]
        c0 = self.rect_c[rect] - self.rect_a[rect] - self.rect_b[rect]
        c2 = self.rect_c[rect] + self.rect_a[rect] + self.rect_b[rect]
        halves = [np.stack([c0, self.rect_c[rect] + self.rect_a[rect] - self.rect_b[rect], c2], 1),
                  np.stack([c0, c2, self.rect_c[rect] - self.rect_a[rect] + self.rect_b[rect]], 1)]
        corners = np.concatenate([self.tri_v[tri]] + halves).reshape(-1, 3, 3)
        twice = np.concatenate([rect, rect])
        self.poly = polygon_rows(corners, np.concatenate([self.tri_n[tri], self.rect_n[twice]]),
                                 np.concatenate([self.tri_rad[tri], self.rect_l[twice]]), LUMA)
        self.poly_emitter = np.concatenate([tri, nt + twice]).astype(np.int64)
        self.exact = exact
        self.exact_prob = float(self.prob[exact].sum()) if c else 0.0
        #: BVH triangles whose emission bounce rays no longer count (next-event estimation
        #: takes all of their direct light)
        self.exact_tri = self.tri[tri]

    def exact_tables(self) -> tuple:
        """``(poly (Q, 20), exact (C,) bool, exact_prob (1,))`` for
        :func:`usdrad.trace.kernels.begin_vertex` (at least one row of ``exact``)."""
        flags = self.exact if self.exact.size else np.zeros(1, bool)
        return (np.ascontiguousarray(self.poly), np.ascontiguousarray(flags),
                np.array([self.exact_prob]))

    def _sample_exact(self, rows, x, n, u0, u1, u2, pick):
        """Next-event samples of the exact emitters for points ``rows`` (k,) whose pick
        chose one of them (as :func:`usdrad.trace.kernels.begin_vertex`): a LightSample and
        each sample's emitter (its own rows)."""
        k = rows.size
        lo = np.where(pick > 0, self.cdf[np.maximum(pick - 1, 0)], 0.0)
        ux = np.minimum(np.maximum((u0 - lo) / self.prob[pick], 0.0), 1.0)
        seed = (((u1 * 4294967296.0).astype(np.uint64) << np.uint64(32))
                ^ (u2 * 4294967296.0).astype(np.uint64))
        ok, q = np.empty(k, bool), np.empty(k, np.int64)
        w, t, g = np.empty((k, 3)), np.empty(k), np.empty((k, 3))
        exact_samples(self.poly, np.ascontiguousarray(x[rows]), np.ascontiguousarray(n[rows]),
                      ux, np.ascontiguousarray(u1), np.ascontiguousarray(u2), seed, ok, q, w,
                      t, g)
        ok = np.flatnonzero(ok)
        q, w, t, g = q[ok], w[ok], t[ok], g[ok]
        y = x[rows[ok]] + w * t[:, None]
        ny = self.poly[q, 12:15]
        e = y + end_distances(y, ny, t, self.floor)[:, None] * ny - x[rows[ok]]
        dist = np.sqrt(dot3(e, e))
        e = e / np.maximum(dist, 1e-300)[:, None]
        return (LightSample(rows[ok], e, dist, g / self.exact_prob),
                self.poly_emitter[q])

    def _groups(self, scene: Scene) -> None:
        """Per-light bakes' groups: one per UsdLux light (named by its prim, or its path
        where two share a name) and ``emission`` for emissive geometry. ``group_names``;
        ``group`` (C,) int64 each emitter's group (selection order); ``env_parts``: the
        constant domes as ``(group, radiance (3,), lit (P + 1,) bool or None)``;
        ``dome_group`` the textured dome's (-1: none)."""
        lights = list(scene.lights)
        base = [lt.path.rsplit("/", 1)[-1] for lt in lights]
        names = [b if base.count(b) == 1 else lt.path.strip("/").replace("/", "_")
                 for b, lt in zip(base, lights)]
        glows = bool(self.tri.size) or bool(np.any(self.tri_textured))
        emission = -1
        if glows:
            emission = len(names)
            names.append("emission" if "emission" not in names else "emission_geometry")
        self.group_names = names
        index = {id(lt): k for k, lt in enumerate(lights)}
        order = (self.rect + self.disk + self.sphere + self.distant
                 + ([self.dome.light] if self.dome.active else []))
        self.group = np.array([emission] * self.type_count[0] + [index[id(lt)] for lt in order],
                              np.int64)
        self.emission_group = emission
        self.dome_group = index[id(self.dome.light)] if self.dome.active else -1
        links = scene.links or {}
        parts = []
        for lt in lights:
            if isinstance(lt, DomeLight) and not lt.textured:
                m = links.get(lt.path, (None, None))[0]
                parts.append((index[id(lt)], np.asarray(lt.radiance, np.float64),
                              None if m is None else np.append(np.asarray(m, bool), True)))
        self.env_parts = parts

    def picks(self, u0: np.ndarray) -> np.ndarray:
        """The emitter (selection order) each pick uniform ``u0`` (m,) chooses: (m,) int64."""
        return np.minimum(np.searchsorted(self.cdf, u0, side="right"), self.count - 1)

    def _links(self, scene: Scene) -> None:
        """Light and shadow linking as tables over (emitter in selection order, prim).

        ``lit`` (C, P + 1) bool: which prims each emitter lights (emissive triangles light
        all); ``shadow`` (C, P + 1) bool: which prims block it, and ``shadow_linked`` (C,)
        whether that is not every prim; ``env_prim`` (P + 1, 3): the constant domes'
        radiance seen from each prim. All None without linking (``linked`` False). The last
        column stands for a point on no prim (every light reaches it)."""
        self.lit = self.shadow = self.shadow_linked = self.env_prim = None
        self.linked = False
        links = scene.links or {}
        p = len(scene.prims)
        used = [lt for lt in scene.lights if lt.path in links]
        if not used:
            return
        for lt in used:
            if isinstance(lt, DomeLight) and links[lt.path][1] is not None:
                raise UsdradError("shadow linking on a DomeLight is not supported (its light "
                                  "arrives along every escaping ray); remove "
                                  "collection:shadowLink's includes/excludes or set "
                                  "includeRoot", file=scene.source or None, prim=lt.path)

        def mask(lt, which):
            m = links.get(lt.path, (None, None))[which]
            return np.ones(p + 1, bool) if m is None else np.append(np.asarray(m, bool), True)

        order = (self.rect + self.disk + self.sphere + self.distant
                 + ([self.dome.light] if self.dome.active else []))
        ones = np.ones((self.type_count[0], p + 1), bool)
        self.lit = np.concatenate([ones, np.array([mask(lt, 0) for lt in order],
                                                  bool).reshape(-1, p + 1)])
        self.shadow = np.concatenate([ones, np.array([mask(lt, 1) for lt in order],
                                                     bool).reshape(-1, p + 1)])
        self.shadow_linked = ~np.all(self.shadow, axis=1)
        env = np.zeros((p + 1, 3))
        for lt in scene.lights:
            if isinstance(lt, DomeLight) and not lt.textured:
                env += mask(lt, 0)[:, None] * np.asarray(lt.radiance)[None, :]
        self.env_prim = env
        self.linked = True

    @staticmethod
    def _textured_dome(lights, scene):
        """The one textured dome light of ``lights``, or None (two are refused)."""
        domes = [lt for lt in lights if isinstance(lt, DomeLight) and lt.textured]
        if len(domes) > 1:
            raise UsdradError(f"{len(domes)} textured DomeLights ({domes[0].path}, "
                              f"{domes[1].path}): usdrad lights a scene with at most one "
                              "environment texture", file=scene.source or None)
        return domes[0] if domes else None

    def dome_tables(self, compensated: bool = True) -> tuple:
        """The textured dome's tables for the kernels (:meth:`DomeMap.tables`), with its
        selection probability (``compensated=False``: the particles' distribution)."""
        sel = float(self.prob[self.count - 1]) if self.dome.active and not self.empty else 0.0
        return tuple(np.ascontiguousarray(t) for t in self.dome.tables(sel, compensated))

    def escaped(self, d: np.ndarray, cos_b: np.ndarray) -> np.ndarray:
        """What cosine rays (n, 3) leaving the scene add from a textured dome: ``pi L w_b``
        per unit throughput (n, 3), ``w_b`` the power-heuristic weight against next-event
        samples (a sun the texel samples find every time gets almost nothing from the cosine
        rays that stumble on it, which the balance heuristic would let through as noise)
        (``cos_b`` (n,) the rays' cosines to their normals)."""
        out = np.zeros((d.shape[0], 3))
        if not self.dome.active or d.shape[0] == 0:
            return out
        pdf, rad = np.empty(d.shape[0]), np.empty((d.shape[0], 3))
        dome_lookup(self.dome_tables(), np.ascontiguousarray(d, np.float64), pdf, rad)
        p_b = cos_b / np.pi
        p_l = self.dome_tables()[6][0] * pdf
        den = p_b * p_b + p_l * p_l
        ok = den > 0
        out[ok] = rad[ok] * (np.pi * (p_b[ok] * p_b[ok]) / den[ok])[:, None]
        return out

    @staticmethod
    def _triangle_means(surface, tri: np.ndarray, n: int = 8) -> np.ndarray:
        """Mean emission of textured triangles (T,) from an n x n midpoint grid folded into
        each triangle: (T, 3). It sets only how often next-event estimation picks each
        triangle (any positive share is unbiased: cosine rays reach the rest)."""
        g = (np.arange(n) + 0.5) / n
        a, b = np.meshgrid(g, g, indexing="ij")
        a, b = a.ravel(), b.ravel()
        fold = a + b > 1
        a[fold], b[fold] = 1 - a[fold], 1 - b[fold]
        q = a.size
        vals = surface.at_hits(1, np.repeat(tri, q), np.tile(a, tri.size), np.tile(b, tri.size),
                               surface.scene.emission)
        return vals.reshape(tri.size, q, 3).mean(axis=1)

    def textured_rows(self) -> np.ndarray:
        """Per emissive triangle (selection order): its BVH triangle where its emission is a
        texture, else -1: (count,) int64 (at least one entry, for the kernels)."""
        rows = np.where(self.tri_textured[self.tri], self.tri, -1).astype(np.int64)
        return rows if rows.size else np.full(1, -1, np.int64)

    def _stack(self):
        def arr(group, attr):
            return np.array([getattr(lt, attr) for lt in group], dtype=np.float64).reshape(
                len(group), 3)

        self.rect_c, self.rect_a, self.rect_b = (arr(self.rect, k) for k in ("center", "axis_u", "axis_v"))
        self.rect_n, self.rect_l = arr(self.rect, "normal"), arr(self.rect, "radiance")
        self.rect_area = np.array([lt.area for lt in self.rect], dtype=np.float64)
        self.disk_c, self.disk_a, self.disk_b = (arr(self.disk, k) for k in ("center", "axis_u", "axis_v"))
        self.disk_n, self.disk_l = arr(self.disk, "normal"), arr(self.disk, "radiance")
        self.disk_area = np.array([lt.area for lt in self.disk], dtype=np.float64)
        self.sph_c, self.sph_l = arr(self.sphere, "center"), arr(self.sphere, "radiance")
        self.sph_r = np.array([lt.radius for lt in self.sphere], dtype=np.float64)
        self.dist_w, self.dist_l = arr(self.distant, "to_light"), arr(self.distant, "radiance")
        self.dist_cos = np.array([lt.cos_half for lt in self.distant], dtype=np.float64)

    def tables(self) -> tuple:
        """The emitters as flat tables for the compiled kernels (:mod:`usdrad.trace.kernels`).

        Returns ``(cdf, prob, bounds, planar, cone)``: ``cdf``, ``prob`` (C,), empty when
        nothing emits; ``bounds`` (6,) int64, where each kind starts in the selection order
        (triangles, rects, disks, spheres, distant lights). ``planar`` (triangles + rects +
        disks, 16), rows in selection order, columns: origin or first vertex (0:3), first axis
        or edge (3:6), second (6:9), normal (9:12), radiance (12:15), 1/area (15). ``cone``
        (spheres + distant lights, 7): centre or direction (0:3), radius or cos(half angle) (3),
        radiance (4:7). ``bounds`` (7,) ends with the textured dome (at most one, sampled
        from :meth:`dome_tables`).
        """
        planar = np.concatenate([
            np.column_stack([self.tri_v0, self.tri_e1, self.tri_e2, self.tri_n, self.tri_rad,
                             self.tri_inv_area]).reshape(-1, 16),
            np.column_stack([self.rect_c, self.rect_a, self.rect_b, self.rect_n, self.rect_l,
                             1.0 / self.rect_area]).reshape(-1, 16),
            np.column_stack([self.disk_c, self.disk_a, self.disk_b, self.disk_n, self.disk_l,
                             1.0 / self.disk_area]).reshape(-1, 16)])
        cone = np.concatenate([
            np.column_stack([self.sph_c, self.sph_r, self.sph_l]).reshape(-1, 7),
            np.column_stack([self.dist_w, self.dist_cos, self.dist_l]).reshape(-1, 7)])
        bounds = np.cumsum([0] + self.type_count).astype(np.int64)
        cdf, prob = (np.zeros(0), np.zeros(0)) if self.empty else (self.cdf, self.prob)
        return tuple(np.ascontiguousarray(t) for t in (cdf, prob, bounds, planar, cone))

    @property
    def empty(self) -> bool:
        return self.count == 0 or not np.any(self.prob > 0)

    def sample(self, x: np.ndarray, n: np.ndarray, u0, u1, u2, prim=None,
               exact: bool = False) -> LightSample:
        """One emitter sample for each point ``x`` (m, 3) with normal ``n`` (m, 3).

        Emissive-triangle samples carry the balance-heuristic weight against cosine sampling,
        so that bounce rays hitting the same triangles count the rest; analytic lights are not
        in the BVH and take the full estimate here. With ``exact`` (the path tracer at its first
        vertices, whose bounces count no hit on them: ``polygon.EXACT_DEPTH``), a pick of
        an exact emitter (:meth:`_exact`) samples them all in proportion to their unoccluded
        light, and ``source`` says which one each sample landed on. With linking (``linked``), ``prim``
        (m,) int64 gives each point's prim: samples of lights that do not light it are
        dropped, and the rest carry their emitter in ``light`` (for shadow linking).
        """
        ls = self._sample(x, n, u0, u1, u2, exact)
        if not self.linked:
            return ls
        if prim is None:
            raise UsdradError("light linking needs each point's prim here (an internal "
                              "caller passed none)")
        pick = np.minimum(np.searchsorted(self.cdf, u0, side="right"), self.count - 1)
        light = pick[ls.rows]
        keep = np.flatnonzero(self.lit[light, np.asarray(prim)[ls.rows]])
        return LightSample(ls.rows[keep], ls.direction[keep], ls.dist[keep], ls.weight[keep],
                           light[keep], None if ls.source is None else ls.source[keep])

    def env_at(self, prim) -> np.ndarray:
        """The constant domes' radiance seen from points on ``prim`` (k,): (k, 3)."""
        if self.env_prim is None:
            return np.broadcast_to(self.env, (np.shape(prim)[0], 3))
        return self.env_prim[prim]

    def dome_lights(self, prim) -> np.ndarray:
        """Whether the textured dome lights points on ``prim`` (k,): (k,) bool."""
        if self.lit is None or not self.dome.active:
            return np.ones(np.shape(prim)[0], bool)
        return self.lit[self.count - 1, prim]

    def _sample(self, x: np.ndarray, n: np.ndarray, u0, u1, u2,
                exact: bool = False) -> LightSample:
        m = x.shape[0]
        if self.empty or m == 0:
            return LightSample.none()
        pick = np.minimum(np.searchsorted(self.cdf, u0, side="right"), self.count - 1)
        bounds = np.cumsum([0] + self.type_count)
        parts = []
        source = None
        other = np.ones(m, bool)
        if exact and self.poly.shape[0] and np.any(self.exact[pick]):
            other = ~self.exact[pick]
            rows = np.flatnonzero(~other)
            ls, src = self._sample_exact(rows, x, n, u0[rows], u1[rows], u2[rows], pick[rows])
            parts.append(ls)
            source = pick.copy()
            source[ls.rows] = src

        def finish(rows, y, ny, p_area, rad, mis):
            d = y - x[rows]
            r2 = dot3(d, d)
            r = np.sqrt(r2)
            w = d / np.maximum(r, 1e-300)[:, None]
            cos_x = dot3(w, n[rows])
            cos_y = -dot3(w, ny)
            # the shadow ray ends at y offset along the emitter's normal: in front of it,
            # and on the same side as y of any surface meeting it at an edge
            e = y + end_distances(y, ny, r, self.floor)[:, None] * ny - x[rows]
            dist = np.sqrt(dot3(e, e))
            e = e / np.maximum(dist, 1e-300)[:, None]
            ok = np.flatnonzero((cos_x > 0) & (cos_y > 0) & (r > 0))
            p_w = self.prob[pick[rows[ok]]] * p_area[ok] * r2[ok] / cos_y[ok]
            denom = p_w + cos_x[ok] / np.pi if mis else p_w
            wt = rad[ok] * (cos_x[ok] / denom)[:, None]
            if self.shaped and not mis:
                wt = wt * self._shaping(pick[rows[ok]], -w[ok], cos_y[ok])
            parts.append(LightSample(rows[ok], e[ok], dist[ok], wt))

        single = self.type_count[0] == self.count and source is None
        if single or np.any((pick < bounds[1]) & other):
            rows = np.arange(m) if single else np.flatnonzero((pick < bounds[1]) & other)
            k = pick[rows]
            su = np.sqrt(u1[rows])
            a = su * (1.0 - u2[rows])   # uniform on the triangle v0 + a e1 + b e2
            b = su * u2[rows]
            y = self.tri_v0[k] + a[:, None] * self.tri_e1[k] + b[:, None] * self.tri_e2[k]
            rad = self.tri_rad[k]
            tex = np.flatnonzero(self.tri_textured[self.tri[k]])
            if tex.size:   # textured emitters: their radiance at the sampled point
                rad = rad.copy()
                rad[tex] = self.surface.at_hits(1, self.tri[k[tex]], a[tex], b[tex],
                                                self.surface.scene.emission) / np.pi
            finish(rows, y, self.tri_n[k], self.tri_inv_area[k], rad, True)
        if single:
            return parts[0]
        sel = (pick >= bounds[1]) & (pick < bounds[2]) & other
        if np.any(sel):
            rows = np.flatnonzero(sel)
            k = pick[rows] - bounds[1]
            y = (self.rect_c[k] + (2 * u1[rows] - 1)[:, None] * self.rect_a[k]
                 + (2 * u2[rows] - 1)[:, None] * self.rect_b[k])
            finish(rows, y, self.rect_n[k], 1.0 / self.rect_area[k], self.rect_l[k], False)
        sel = (pick >= bounds[2]) & (pick < bounds[3])
        if np.any(sel):
            rows = np.flatnonzero(sel)
            k = pick[rows] - bounds[2]
            dx, dy = concentric_disk(u1[rows], u2[rows])
            y = self.disk_c[k] + dx[:, None] * self.disk_a[k] + dy[:, None] * self.disk_b[k]
            finish(rows, y, self.disk_n[k], 1.0 / self.disk_area[k], self.disk_l[k], False)
        sel = (pick >= bounds[3]) & (pick < bounds[4])
        if np.any(sel):
            rows = np.flatnonzero(sel)
            k = pick[rows] - bounds[3]
            parts.append(self._sample_spheres(rows, k, x, n, u1[rows], u2[rows],
                                              self.prob[pick[rows]], pick[rows]))
        sel = (pick >= bounds[4]) & (pick < bounds[5])
        if np.any(sel):
            rows = np.flatnonzero(sel)
            k = pick[rows] - bounds[4]
            parts.append(self._sample_distant(rows, k, n, u1[rows], u2[rows],
                                              self.prob[pick[rows]]))
        sel = pick >= bounds[5]
        if np.any(sel):
            rows = np.flatnonzero(sel)
            parts.append(self._sample_dome(rows, n, u1[rows], u2[rows], self.prob[pick[rows]]))
        if not parts:
            return LightSample.none()
        if len(parts) == 1:
            ls = parts[0]
        else:
            ls = LightSample(*(np.concatenate([getattr(p, f) for p in parts])
                               for f in ("rows", "direction", "dist", "weight")))
        if source is not None:
            ls.source = source[ls.rows]
        return ls

    def _shaping(self, pick, e, cos_focus) -> np.ndarray:
        """ShapingAPI factors (k, 3) of emitters ``pick`` (k,) towards the unit directions
        ``e`` (k, 3) leaving them (1 where unshaped)."""
        out = np.ones((pick.size, 3))
        on = np.flatnonzero(self.shape[0][pick, 0] > 0)
        if on.size:
            f = np.empty((on.size, 3))
            shape_factors(self.shape, pick[on].astype(np.int64),
                          np.ascontiguousarray(e[on], np.float64),
                          np.ascontiguousarray(cos_focus[on], np.float64), f)
            out[on] = f
        return out

    def _sample_spheres(self, rows, k, x, n, u1, u2, psel, pick=None) -> LightSample:
        """Uniform directions in each sphere's visible cone (exact solid-angle sampling)."""
        to_c = self.sph_c[k] - x[rows]
        dc = np.linalg.norm(to_c, axis=1)
        rad = self.sph_r[k]
        outside = dc > rad * (1 + 1e-9)
        with np.errstate(invalid="ignore", divide="ignore"):
            axis = to_c / dc[:, None]
            sin2 = np.clip((rad / dc) ** 2, 0.0, 1.0)
            cos_max = np.sqrt(1.0 - sin2)
            cos_t = 1.0 - u1 * (1.0 - cos_max)
            sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
            cp, sp = cos_sin_2pi(u2)
            t, b = orthonormal_frame(np.nan_to_num(axis))
            w = (t * (sin_t * cp)[:, None] + b * (sin_t * sp)[:, None]
                 + axis * cos_t[:, None])
            hit = dc * cos_t - np.sqrt(np.maximum(0.0, rad**2 - (dc * sin_t) ** 2))
            pdf = psel / (2 * np.pi * (1.0 - cos_max))
            cos_x = dot3(w, n[rows])
            ok = np.flatnonzero(outside & (cos_x > 0) & (1.0 - cos_max > 0))
            wt = self.sph_l[k[ok]] * (cos_x[ok] / pdf[ok])[:, None]
            if self.shaped and pick is not None:
                # the emitting point's normal (focus) and the light's axis (cone)
                y = x[rows[ok]] + w[ok] * hit[ok, None]
                ns = (y - self.sph_c[k[ok]]) / rad[ok, None]
                j = pick[ok]
                wt = wt * self._shaping(j, -w[ok], -dot3(w[ok], ns))
        end = x[rows[ok]] + w[ok] * hit[ok, None]
        return LightSample(rows[ok], w[ok],
                           hit[ok] - end_distances(end, w[ok], hit[ok], self.floor), wt)

    def _sample_distant(self, rows, k, n, u1, u2, psel) -> LightSample:
        """Uniform directions in each distant light's cone; shadow rays leave the scene."""
        cos_max = self.dist_cos[k]
        axis = self.dist_w[k]
        cos_t = 1.0 - u1 * (1.0 - cos_max)
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
        cp, sp = cos_sin_2pi(u2)
        t, b = orthonormal_frame(axis)
        w = (t * (sin_t * cp)[:, None] + b * (sin_t * sp)[:, None]
             + axis * cos_t[:, None])
        cos_x = dot3(w, n[rows])
        ok = np.flatnonzero(cos_x > 0)
        pdf = psel[ok] / (2 * np.pi * (1.0 - cos_max[ok]))
        return LightSample(rows[ok], w[ok], np.full(ok.size, self.far),
                           self.dist_l[k[ok]] * (cos_x[ok] / pdf)[:, None])

    def _sample_dome(self, rows, n, u1, u2, psel) -> LightSample:
        """Directions from the textured dome's texel distribution, weighted by the power
        heuristic against cosine rays (which see the dome where they escape)."""
        k = rows.size
        w, pdf, rad = np.empty((k, 3)), np.empty(k), np.empty((k, 3))
        dome_sample(self.dome_tables(), np.ascontiguousarray(u1, np.float64),
                    np.ascontiguousarray(u2, np.float64), w, pdf, rad)
        cos_x = dot3(w, n[rows])
        ok = np.flatnonzero((cos_x > 0) & (pdf > 0))
        p_l = psel[ok] * pdf[ok]
        p_b = cos_x[ok] / np.pi
        f = cos_x[ok] * p_l / (p_l * p_l + p_b * p_b)
        return LightSample(rows[ok], w[ok], np.full(ok.size, self.far), rad[ok] * f[:, None])

    def bounce_pdf(self, tri: np.ndarray, t: np.ndarray, cos_y: np.ndarray) -> np.ndarray:
        """Solid-angle pdf with which next-event estimation picks the hit point: (n,)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cos_y > 0, self.sel_over_area[tri] * t * t / cos_y, 0.0)
