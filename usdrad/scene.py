"""The neutral scene description: plain numpy, no pxr.

A :class:`Scene` is what the reader hands to the numerics. Every surface is split into
*patches*: quads (bilinear (u,v) map, so non-planar quads are exact) or triangles
(barycentric map). Emitted radiosity ``E`` is exitance (pi times radiance); UsdLux lights are
kept separately as analytic emitters that light the scene but do not occlude or reflect.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

QUAD = 4
TRI = 3

#: How a patch maps its (u,v) domain to 3D (``Scene.surface``): from its corners (bilinear
#: quads, affine triangles), by a patch tree of B-splines (subdivision surfaces), or as an
#: implicit prim's exact surface.
FLAT, SPLINE, SHAPE = 0, 1, 2


@dataclass
class PrimInfo:
    """One baked (or occluding) mesh prim.

    Attributes
    ----------
    path : str
        Prim path on the composed stage (instance proxies included).
    bake : bool
        False for occluder-only prims: traced, never written.
    instance_root : str or None
        Path of the instanceable ancestor to de-instance in the bake layer.
    double_sided : bool
        Source ``doubleSided``: both sides are baked (the back into
        ``primvars:radiosity:back``).
    textured : bool
        Some face's albedo comes from a texture (the bake writes ``primvars:irradiance``).
    xform : (4, 4) float64 or None
        Local-to-world matrix (row-vector convention) the patches were placed with.
    """

    path: str
    bake: bool = True
    instance_root: str | None = None
    double_sided: bool = False
    settings: dict = field(default_factory=dict)
    textured: bool = False
    xform: np.ndarray | None = None


@dataclass
class _PlanarLight:
    """A one-sided planar emitter spanned by ``axis_u`` and ``axis_v`` (3,) about ``center``.

    ``normal`` (3,) is the emitting direction (the light's local -Z), ``radiance`` (3,) linear
    RGB. Subclasses say which part of the plane emits through ``_SHAPE_AREA``. ``shaping``
    (13,) or None: UsdLux ShapingAPI (:mod:`usdrad.usd.shaping_api`), ``ies`` (181, 361) or
    None its IES profile (:mod:`usdrad.usd.ies`).
    """

    path: str
    center: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    normal: np.ndarray
    radiance: np.ndarray
    shaping: np.ndarray | None = None
    ies: np.ndarray | None = None
    _SHAPE_AREA = 0.0

    @property
    def area(self) -> float:
        return float(self._SHAPE_AREA * np.linalg.norm(np.cross(self.axis_u, self.axis_v)))


@dataclass
class RectLight(_PlanarLight):
    """Parallelogram ``y = center + s*axis_u + t*axis_v``, s, t in [-1, 1]."""

    _SHAPE_AREA = 4.0


@dataclass
class DiskLight(_PlanarLight):
    """Elliptic disk ``y = center + r*cos(p)*axis_u + r*sin(p)*axis_v``, r in [0, 1]."""

    _SHAPE_AREA = np.pi


@dataclass
class SphereLight:
    """Sphere emitting outward with uniform radiance (times ``shaping`` (13,) and ``ies``, if
    any: :class:`_PlanarLight`)."""

    path: str
    center: np.ndarray
    radius: float
    radiance: np.ndarray
    shaping: np.ndarray | None = None
    ies: np.ndarray | None = None

    @property
    def area(self) -> float:
        return float(4.0 * np.pi * self.radius**2)


@dataclass
class DistantLight:
    """Light from a distant disk of angular diameter ``2 * acos(cos_half)`` around
    ``to_light`` (3,) (unit, pointing at the light), with uniform ``radiance`` (3,)."""

    path: str
    to_light: np.ndarray
    cos_half: float
    radiance: np.ndarray

    @property
    def solid_angle(self) -> float:
        return float(2.0 * np.pi * (1.0 - self.cos_half))


@dataclass
class DomeLight:
    """An environment seen by every ray that leaves the scene.

    Without ``image`` it is constant: ``radiance`` (3,). With ``image`` (H, W, 3) float64, a
    latlong map of radiance (intensity, exposure and colour applied; ``radiance`` then holds
    that scale (3,)): row 0 is the light's +Y pole, column 0 longitude +pi, longitude 0 along
    the light's +Z, +pi/2 along +X (OpenEXR's latlong convention, as UsdLux documents it).
    ``frame`` (3, 3) turns light-space directions into world ones (row vectors:
    ``world = local @ frame``; a rotation, or a reflection for a mirrored light).
    """

    path: str
    radiance: np.ndarray
    image: np.ndarray | None = None
    frame: np.ndarray | None = None
    file: str = ""

    @property
    def textured(self) -> bool:
        return self.image is not None


@dataclass
class Refined:
    """A prim baked as flat triangles of a refined control mesh (Loop subdivision): its
    patches, in order, are these triangles, and what the writer resamples follows from them.

    Attributes
    ----------
    tris : (T, 3) int64
        Rows of ``stencil`` at each triangle's corners.
    bary : (T, 3, 3) float64
        Each corner in barycentric coordinates of its control face's three corners (data
        linear over a face: ``varying``, ``faceVarying``).
    stencil : (n_k, n) scipy.sparse.csr_matrix
        Values at the refined points (their limit) from the source points (``vertex`` data).
    levels : int
        Uniform refinement steps taken.
    index : (T,) int64
        Each triangle's index among all faces of that level (face-varying data refine their
        own mesh the same way and pick these).
    tags : object
        The control mesh's creasing tags (``usdrad.usd.subdivision.SubdivisionTags``).
    """

    tris: np.ndarray
    bary: np.ndarray
    stencil: object
    levels: int = 0
    index: np.ndarray | None = None
    tags: object = None


@dataclass
class Curved:
    """Control data of the curved patches of a scene (plain numpy).

    Attributes
    ----------
    node_child : (N, 4) int64
        Patch-tree nodes: children in quadtree order, -1 at leaves.
    node_leaf : (N,) int64
        Leaf index of each leaf node (-1 for inner nodes).
    ctrl : (L, 16, 3) float64
        World-space B-spline control points of each leaf (point (i, j) at ``4 j + i``).
    ctrl_local : (L, 16, 3) float64
        The same in the prim's local space (what the writer authors).
    shape : (S, SHAPE_FIELDS) float64
        Implicit patches' parameters (:mod:`usdrad.surface.shapes`), in the prim's space.
    shape_xform : (S, 4, 4) float64
        Local-to-world matrix of each implicit patch (row-vector convention).
    hull : (H, 3) float64
        World points whose bounding box holds every curved patch (a B-spline lies in the
        hull of its control points; implicit patches add points of their exact bounds).
    stencils : dict
        Per prim index: ``(leaf offset, PatchTrees)``, for resampling vertex data.
    """

    node_child: np.ndarray
    node_leaf: np.ndarray
    ctrl: np.ndarray
    ctrl_local: np.ndarray
    shape: np.ndarray
    shape_xform: np.ndarray
    hull: np.ndarray
    stencils: dict = field(default_factory=dict)


@dataclass
class Scene:
    """All patches of a stage, in world space.

    Attributes
    ----------
    kind : (P,) int8
        ``QUAD`` or ``TRI``.
    corners : (P, 4, 3) float64
        World-space corners in face-vertex order (triangles repeat corner 2 as corner 3).
    corners_local : (P, 4, 3) float64
        The same corners in the prim's local space (what the writer authors).
    sign : (P,) float64
        +1 for right-handed faces, -1 for left-handed: front normal is sign * (x_u x x_v).
    albedo : (P, 3) float64
        Diffuse reflectance in [0, 1).
    emission : (P, 3) float64
        Emitted radiosity (exitance, pi * radiance).
    prim : (P,) int32
        Index into :attr:`prims`.
    face : (P,) int32
        Source face index within the prim.
    points : (P, 4) int64
        Source point indices of the corners (for topological welding); -1 where absent.
    fvert : (P, 4) int64
        Face-vertex (corner) offsets into the prim's faceVertexIndices, for resampling
        faceVarying primvars; -1 where absent.
    group : (P,) int64
        Smoothing group: patches of one group share vertices, so continuous bases are
        continuous across them; creases and material changes start a new group.
    st : (P, 4, 2) float64
        Texture coordinates at the corners (zero where no texture reads them).
    texture : (P, 3) int64
        Rows of :attr:`textures`' bindings that give each patch's albedo, emission and
        cut-out opacity; -1 where the constant ``albedo`` / ``emission`` hold (and the
        patch is opaque). For a textured patch ``albedo`` and ``emission`` hold the
        texture's mean.
    textures : usdrad.texture.TextureTable or None
        Images and bindings (None: no material reads a texture).
    surface : (P,) int8 or None
        ``FLAT`` (None: all flat), ``SPLINE`` or ``SHAPE`` (see :class:`Curved`).
    surface_ref : (P,) int64 or None
        Root node (``SPLINE``) or shape row (``SHAPE``) of each curved patch.
    curved : Curved or None
    corner_key : (P, 4, 4) int32 (int64 past 2**31 ids) or None
        Canonical vertex key ``(type, a, b, c)`` of each patch corner, and
    edge_key : (P, 4, 4) int32 (int64 past 2**31 ids) or None
        of each patch edge ``(A, B, t0, t1)`` (the edge runs from ``t0`` to ``t1``, in
        ``mesh.RES`` units, along ``A -> B``), for patches that are parts of a source face
        (an n-sided face of a subdivision or bilinear mesh); None: from ``points``.
    refined : dict
        Prim index -> :class:`Refined` for prims baked as refined triangles (Loop meshes).
    links : dict
        UsdLux light and shadow linking: light path -> ``(illuminates, shadows)``, each a
        (len(prims),) bool mask or None (every prim); lights absent light every prim and
        are shadowed by every prim.
    """

    kind: np.ndarray
    corners: np.ndarray
    corners_local: np.ndarray
    sign: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    prim: np.ndarray
    face: np.ndarray
    points: np.ndarray
    fvert: np.ndarray
    group: np.ndarray
    prims: list[PrimInfo]
    lights: list = field(default_factory=list)
    source: str = ""
    time: float | None = None
    meters_per_unit: float = 0.01
    up_axis: str = "Y"
    warnings: list[str] = field(default_factory=list)
    skipped_faces: int = 0
    st: np.ndarray | None = None
    texture: np.ndarray | None = None
    textures: object = None
    surface: np.ndarray | None = None
    surface_ref: np.ndarray | None = None
    curved: Curved | None = None
    corner_key: np.ndarray | None = None
    edge_key: np.ndarray | None = None
    refined: dict = field(default_factory=dict)
    links: dict = field(default_factory=dict)

    def __post_init__(self):
        p = self.kind.shape[0]
        if self.st is None:
            self.st = np.zeros((p, 4, 2))
        if self.texture is None:
            self.texture = np.full((p, 3), -1, np.int64)

    @property
    def textured(self) -> bool:
        """Whether any patch reads a texture."""
        return self.textures is not None and bool(np.any(self.texture >= 0))

    @property
    def surfaces(self) -> np.ndarray:
        """``surface`` with None read as all ``FLAT``: (P,) int8."""
        return np.zeros(self.n_patches, np.int8) if self.surface is None else self.surface

    def curved_patches(self, patch: np.ndarray) -> np.ndarray:
        """Which of ``patch`` (k,) are curved: (k,) bool."""
        if self.surface is None:
            return np.zeros(np.shape(patch), bool)
        return self.surface[patch] != FLAT

    @property
    def n_patches(self) -> int:
        return int(self.kind.shape[0])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of all patch corners and lights, each (3,)."""
        pts = [self.corners.reshape(-1, 3)]
        if self.curved is not None and len(self.curved.hull):
            pts.append(self.curved.hull)
        for light in self.lights:
            if isinstance(light, (_PlanarLight, SphereLight)):   # lights with a place
                pts.append(np.atleast_2d(light.center))
        # column by column, without a joint copy: min(axis=0) of an (n, 3) array is ~7x slower
        # (a three-wide inner loop), and this runs on every patch corner of the scene
        return (np.array([min(p[:, k].min() for p in pts) for k in range(3)]),
                np.array([max(p[:, k].max() for p in pts) for k in range(3)]))

    @property
    def diagonal(self) -> float:
        lo, hi = self.bounds
        return float(max(np.linalg.norm(hi - lo), 1e-300))

    def has_emitters(self) -> bool:
        return bool(self.lights) or bool(np.any(self.emission > 0))
