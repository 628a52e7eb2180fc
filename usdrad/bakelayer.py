"""Reading bake layers (and cameras) back from disk into numpy (pxr stays here).

A bake layer composed over its source, ``subLayers = [bake, source]`` (or the wrapper stage
``usdrad compose`` writes, which reads the same), is the scene with baked lighting: the
refined topology and ``primvars:radiosity`` on every baked mesh.
:func:`read_bake` returns it as plain arrays per prim, in world space, with the settings the
baker stored in ``customLayerData['usdrad']``. :func:`read_camera` turns a
``UsdGeom.Camera`` into a position, a view direction and a field of view.

:func:`field_from_layer` goes the other way round from the writer: for a uniform bake it
rebuilds the quadtree elements of the source scene and puts the layer's primvar values
back into a :class:`~usdrad.bases.Field` (pure numpy; the writer's own
:func:`~usdrad.writer.layer.prim_outputs` says where each value went).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from . import mesh
from .bases import nodal_field
from .errors import UsdradError
from .files import file_hash
from .plan import BakePlan
from .settings import BakeSettings
from .usd.stage import composition_errors, layer_files, open_layer, open_stage
from .writer.layer import prim_outputs
from .writer.wrapper import read_wrapper


@dataclass
class BakedPrim:
    """One mesh of a composed bake.

    Attributes
    ----------
    path : str
    points : (n, 3) float64
        World-space points.
    points_local : (n, 3) float64
        Points as authored (the prim's local space).
    counts : (F,) int64
    indices : (sum(counts),) int64
    radiosity : (M, 3) float64 or None
        ``primvars:radiosity``: M = F (uniform), n (vertex) or sum(counts) (faceVarying);
        None for a mesh the bake did not write.
    stderr : (M, 3) float64 or None
    interpolation : str or None
    source_face : (F,) int64 or None
    primvars : dict
        Further ``primvars:radiosity:*`` and ``primvars:irradiance*`` arrays: name ->
        (values (M, k), interpolation).
    instance_of : str or None
        For a PointInstancer instance drawn from its prototype (not baked): the instancer.
    """

    path: str
    points: np.ndarray
    points_local: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    radiosity: np.ndarray | None = None
    stderr: np.ndarray | None = None
    interpolation: str | None = None
    source_face: np.ndarray | None = None
    primvars: dict = field(default_factory=dict)
    instance_of: str | None = None


@dataclass
class BakeLayer:
    """A bake layer read over its source.

    Attributes
    ----------
    path, source : str
    settings : dict
        ``customLayerData['usdrad']`` (basis, level, samples, method, seed, ...).
    prims : list of BakedPrim
        Every visible mesh of the composed stage, baked or not.
    """

    path: str
    source: str
    settings: dict
    prims: list[BakedPrim]
    time: float | None = None
    up_axis: str = "Y"
    #: What could not be read as it should (broken topology, NaN values): one line each.
    problems: list[str] = field(default_factory=list)
    #: Set when the bake was made from another stage than ``source`` (:func:`foreign_source`).
    foreign: str | None = None

    @property
    def baked(self) -> list[BakedPrim]:
        return [p for p in self.prims if p.radiosity is not None]

    @property
    def unbaked_instances(self) -> int:
        """PointInstancer instances drawn from their prototypes, not baked."""
        return len({p.path.split("]")[0] for p in self.prims if p.instance_of})

    def label(self) -> str:
        """A short human description: ``constant, level 3, 64 spp, pathtrace``."""
        s = self.settings
        parts = [str(s.get("basis", "?"))]
        if "level" in s:
            parts.append(f"level {s['level']}")
        if "samples" in s:
            parts.append(f"{s['samples']} spp")
        if "method" in s:
            parts.append(str(s["method"]))
        return ", ".join(parts)


@dataclass
class CameraView:
    """A pinhole camera in world space.

    Attributes
    ----------
    position, direction, up : (3,) float64
        Eye point, unit view direction, unit up vector.
    vfov : float
        Vertical field of view in degrees.
    aspect : float
        Width / height of the film.
    clipping : (near, far)
    path : str or None
        The camera prim, None for an automatic framing.
    """

    position: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    vfov: float
    aspect: float = 1.0
    clipping: tuple[float, float] = (1e-3, 1e6)
    path: str | None = None

    @property
    def focal_point(self) -> np.ndarray:
        return self.position + self.direction


def _plain(value):
    """USD dictionary values as plain Python."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def read_settings(bake_path: str) -> dict:
    """``customLayerData['usdrad']`` of a bake layer (empty when absent)."""
    return _plain(dict(open_layer(bake_path).customLayerData.get("usdrad", {})))


@dataclass
class LayerPrim:
    """A prim spec of a bake layer that carries ``primvars:radiosity``, as authored.

    Attributes
    ----------
    path : str
    radiosity : (M, 3) float64
    stderr : (M, 3) float64 or None
    interpolation : str
    faces, points : int
        Faces and points of the refined topology.
    source_faces : int
        Distinct source faces the refined faces come from.
    """

    path: str
    radiosity: np.ndarray
    stderr: np.ndarray | None
    interpolation: str
    faces: int
    points: int
    source_faces: int
    #: What is wrong with the prim's bake (broken topology, values that do not fit it), or None.
    problem: str | None = None


@dataclass
class LayerContents:
    """What a bake layer holds on its own, read with Sdf (the source need not exist).

    Attributes
    ----------
    path : str
    settings : dict
        ``customLayerData['usdrad']``.
    up_axis : str or None; meters_per_unit : float or None
    preview_prims : list of str
        Prims carrying the ``usdradPreview`` variant set.
    prims : list of LayerPrim
    """

    path: str
    settings: dict
    up_axis: str | None
    meters_per_unit: float | None
    preview_prims: list[str] = field(default_factory=list)
    prims: list[LayerPrim] = field(default_factory=list)


def _spec_array(spec, name, width=None):
    attr = spec.attributes.get(name) if spec else None
    if attr is None or attr.default is None:
        return None
    a = np.asarray(attr.default, dtype=np.float64)
    return a.reshape(-1, width) if width else a


def read_contents(path: str) -> LayerContents:
    """Provenance, stage metadata and every radiosity primvar of a bake layer, uncomposed.

    Raises
    ------
    UsdradError
        When ``path`` is missing, unreadable, not USD, or not a usdrad bake layer.
    """
    layer = open_layer(path)
    settings = _plain(dict(layer.customLayerData.get("usdrad") or {}))
    if not settings:
        raise UsdradError("not a usdrad bake layer (no customLayerData 'usdrad')", file=path)
    root = layer.pseudoRoot
    out = LayerContents(path, settings,
                        root.GetInfo("upAxis") if root.HasInfo("upAxis") else None,
                        float(root.GetInfo("metersPerUnit"))
                        if root.HasInfo("metersPerUnit") else None)
    found = []

    def visit(p):
        if p.IsPrimPath() and not p.ContainsPrimVariantSelection():
            spec = layer.GetPrimAtPath(p)
            if spec and "primvars:radiosity" in spec.attributes:
                found.append(spec)
            if spec and "usdradPreview" in spec.variantSets:
                out.preview_prims.append(str(p))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    for spec in sorted(found, key=lambda s: str(s.path)):
        rad = _spec_array(spec, "primvars:radiosity", 3)
        if rad is None:
            continue
        counts = _spec_array(spec, "faceVertexCounts")
        pts = _spec_array(spec, "points", 3)
        sf = _spec_array(spec, "primvars:usdrad:sourceFace")
        interp = spec.attributes["primvars:radiosity"].GetInfo("interpolation") or "constant"
        idx = _spec_array(spec, "faceVertexIndices")
        problem = None
        if counts is not None and idx is not None and pts is not None:
            problem = topology_problem(pts, counts.astype(np.int64), idx.astype(np.int64))
            want = {"uniform": len(counts), "vertex": len(pts), "varying": len(pts),
                    "faceVarying": len(idx), "constant": 1}.get(str(interp))
            if problem is None and want is not None and len(rad) != want:
                problem = (f"primvars:radiosity has {len(rad)} values but {interp} "
                           f"interpolation needs {want}")
        out.prims.append(LayerPrim(str(spec.path), rad,
                                   _spec_array(spec, "primvars:radiosity:stderr", 3),
                                   str(interp), 0 if counts is None else len(counts),
                                   0 if pts is None else len(pts),
                                   0 if sf is None else len(np.unique(sf)), problem))
    return out


def compose(bake_path: str, source: str | None = None):
    """``Usd.Stage`` of ``subLayers = [bake, source]``, stage metadata from the bake; or,
    when ``bake_path`` is a wrapper (:mod:`usdrad.writer.wrapper`), the wrapper's own stage (its
    source then replaces ``source``).

    Returns
    -------
    stage, source_path, settings
    """
    wrapper = read_wrapper(bake_path)
    if wrapper is not None:
        return open_stage(wrapper.path), wrapper.source, read_settings(wrapper.bake)
    settings = read_settings(bake_path)
    if not settings:
        raise UsdradError("not a usdrad bake layer (no customLayerData['usdrad'])",
                          file=bake_path)
    source = source or settings.get("source")
    if not source:
        raise UsdradError("the bake does not name its source stage; pass it", file=bake_path)
    open_stage(source)  # clear errors for a missing or broken source
    bake_layer = Sdf.Layer.FindOrOpen(bake_path)
    root = Sdf.Layer.CreateAnonymous("usdrad-render.usda")
    root.subLayerPaths = [os.path.abspath(bake_path), os.path.abspath(source)]
    for key in ("upAxis", "metersPerUnit"):
        if bake_layer.pseudoRoot.HasInfo(key):
            root.pseudoRoot.SetInfo(key, bake_layer.pseudoRoot.GetInfo(key))
    return Usd.Stage.Open(root, Usd.Stage.LoadAll), source, settings


def _time_code(settings: dict, time: float | None):
    if time is None:
        tc = settings.get("timeCode", "default")
        time = None if tc in (None, "default") else float(tc)
    return (Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)), time


def _visible_meshes(stage, tc, instancers: list | None = None):
    """Visible meshes; PointInstancers (and their prototypes) go to ``instancers``."""
    protos = {str(t) for p in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies())
              if p.IsA(UsdGeom.PointInstancer)
              for t in UsdGeom.PointInstancer(p).GetPrototypesRel().GetForwardedTargets()}
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible or \
                img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy) or \
                str(prim.GetPath()) in protos:
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            if instancers is not None:
                instancers.append(prim)
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Mesh):
            yield prim


def _instances(prim, tc) -> list[BakedPrim]:
    """Every instance of a PointInstancer as a world-space copy of its prototype's meshes
    (flat: they are not baked)."""
    pi = UsdGeom.PointInstancer(prim)
    xfs = pi.ComputeInstanceTransformsAtTime(tc, tc, UsdGeom.PointInstancer.IncludeProtoXform,
                                             UsdGeom.PointInstancer.ApplyMask) or []
    ids = np.array(pi.GetProtoIndicesAttr().Get(tc) or [], np.int64)
    mask = np.array(pi.ComputeMaskAtTime(tc) or [True] * len(ids), bool)
    ids = ids[mask][:len(xfs)]
    stage = prim.GetStage()
    world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(tc)).reshape(4, 4)
    cache = UsdGeom.XformCache(tc)
    out = []
    for k, target in enumerate(pi.GetPrototypesRel().GetForwardedTargets()):
        root = stage.GetPrimAtPath(target)
        if not root:
            continue
        inv = np.linalg.inv(np.array(cache.GetLocalToWorldTransform(root)).reshape(4, 4))
        for m in Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimIsActive)):
            if not m.IsA(UsdGeom.Mesh):
                continue
            mesh = UsdGeom.Mesh(m)
            pts = _array(mesh.GetPointsAttr().Get(tc), np.float64, 3)
            counts = _array(mesh.GetFaceVertexCountsAttr().Get(tc), np.int64)
            indices = _array(mesh.GetFaceVertexIndicesAttr().Get(tc), np.int64)
            if pts.size == 0 or counts.sum() != indices.size:
                continue
            rel = np.array(cache.GetLocalToWorldTransform(m)).reshape(4, 4) @ inv
            for i, xf in zip(np.flatnonzero(ids == k), np.asarray(xfs)[ids == k]):
                mat = rel @ np.array(xf).reshape(4, 4) @ world
                out.append(BakedPrim(f"{prim.GetPath()}[{i}]{str(m.GetPath())[len(str(target)):]}",
                                     pts @ mat[:3, :3] + mat[3, :3], pts, counts, indices,
                                     instance_of=str(prim.GetPath())))
    return out


def _array(value, dtype, width=None) -> np.ndarray:
    a = np.asarray(value if value is not None else [], dtype=dtype)
    if width is not None:
        a = a.reshape(-1, width)
    return a


def foreign_source(stage, source: str | None, settings: dict) -> str | None:
    """Why ``source`` is not the stage the bake was made from (another file, other bytes, and
    not a stage that reads it, as a wrapper does), or None."""
    recorded, digest = settings.get("source"), settings.get("sourceHash")
    if not recorded or not source or os.path.realpath(recorded) in layer_files(stage):
        return None
    try:
        if digest and os.path.isfile(source) and file_hash(source) == digest:
            return None                     # a copy of the source
    except OSError:
        pass
    return f"it is a bake of {recorded} (its recorded source), not of {source}"


def read_bake(bake_path: str, source: str | None = None, time: float | None = None) -> BakeLayer:
    """Read a bake composed over its source.

    Parameters
    ----------
    bake_path : str
        The delta layer ``usdrad bake`` wrote.
    source : str, optional
        The stage it was baked from (default: the path recorded in the layer).
    time : float, optional
        Time code (default: the one the bake recorded).
    """
    stage, source, settings = compose(bake_path, source)
    tc, time = _time_code(settings, time)
    cache = UsdGeom.XformCache(tc)
    prims = []
    problems = [str(e) for e in composition_errors(stage, source)]
    foreign = foreign_source(stage, source, settings)
    if foreign:
        problems.insert(0, f"{bake_path}: {foreign}")
    instancers = []
    for prim in _visible_meshes(stage, tc, instancers):
        m = UsdGeom.Mesh(prim)
        why = None
        try:
            pts = _array(m.GetPointsAttr().Get(tc), np.float64, 3)
            counts = _array(m.GetFaceVertexCountsAttr().Get(tc), np.int64)
            indices = _array(m.GetFaceVertexIndicesAttr().Get(tc), np.int64)
        except (ValueError, TypeError):
            pts = counts = indices = np.zeros(0)
            why = "points, faceVertexCounts or faceVertexIndices are not arrays of numbers"
        if why is None and pts.size and counts.size:
            why = topology_problem(pts, counts, indices)
        if why is not None:
            problems.append(f"{bake_path}:{prim.GetPath()}: {why}; not drawn")
            continue
        if pts.size == 0 or counts.size == 0:
            continue
        mat = np.array(cache.GetLocalToWorldTransform(prim), np.float64).reshape(4, 4)
        world = pts @ mat[:3, :3] + mat[3, :3]
        bp = BakedPrim(str(prim.GetPath()), world, pts, counts, indices)
        api = UsdGeom.PrimvarsAPI(prim)
        pv = api.GetPrimvar("radiosity")
        if pv and pv.HasValue():
            bp.radiosity = _array(pv.ComputeFlattened(tc), np.float64, 3)
            bp.interpolation = str(pv.GetInterpolation())
            se = api.GetPrimvar("radiosity:stderr")
            if se and se.HasValue():
                bp.stderr = _array(se.ComputeFlattened(tc), np.float64, 3)
            sf = api.GetPrimvar("usdrad:sourceFace")
            if sf and sf.HasValue():
                bp.source_face = _array(sf.ComputeFlattened(tc), np.int64)
            for other in api.GetPrimvars():
                name = str(other.GetPrimvarName())
                if (name.startswith("radiosity:") and name != "radiosity:stderr" or
                        name.startswith("irradiance")) and other.HasValue():
                    k = 3 if name.startswith("irradiance") else max(int(other.GetElementSize()), 1)
                    vals = _array(other.ComputeFlattened(tc), np.float64)
                    bp.primvars[name] = (vals.reshape(-1, k), str(other.GetInterpolation()))
        if bp.radiosity is not None:
            bad = int(np.count_nonzero(~np.all(np.isfinite(bp.radiosity), axis=1)))
            if bad:
                problems.append(f"{bake_path}:{bp.path}: {bad} of {len(bp.radiosity)} "
                                "primvars:radiosity values are NaN or infinite (drawn black)")
        prims.append(bp)
    for prim in instancers:
        prims += _instances(prim, tc)
    if not any(p.radiosity is not None for p in prims):
        raise UsdradError("no mesh carries primvars:radiosity" + (
            f": {foreign}" if foreign else
            f" that can be read ({problems[0]})" if problems else ""), file=bake_path)
    return BakeLayer(os.path.abspath(bake_path), source, settings, prims, time,
                     str(UsdGeom.GetStageUpAxis(stage)), problems, foreign)


def topology_problem(points: np.ndarray, counts: np.ndarray, indices: np.ndarray) -> str | None:
    """What is wrong with a mesh's topology (points (n, 3)), or None."""
    if np.any(counts < 0):
        return f"faceVertexCounts hold a negative count {int(counts.min())}"
    if int(counts.sum()) != indices.size:
        return (f"faceVertexCounts sum to {int(counts.sum())} but there are {indices.size} "
                "faceVertexIndices")
    if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
        return (f"faceVertexIndices reach {int(indices.min())}..{int(indices.max())} but the "
                f"mesh has {len(points)} points")
    return None


def list_cameras(stage) -> list[str]:
    """Paths of every ``UsdGeom.Camera`` on a stage."""
    return [str(p.GetPath()) for p in Usd.PrimRange(stage.GetPseudoRoot(),
                                                     Usd.TraverseInstanceProxies())
            if p.IsA(UsdGeom.Camera)]


def read_camera(stage_path: str, camera: str | None = None,
                time: float | None = None) -> CameraView | None:
    """The camera at ``camera`` (or the first camera of the stage), None if there is none.

    Raises
    ------
    UsdradError
        When ``camera`` is given but is not a camera on the stage.
    """
    stage = open_stage(stage_path)
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    if camera:
        if not Sdf.Path.IsValidPathString(camera):
            raise UsdradError(f"{camera!r} is not a prim path", file=stage_path)
        prim = stage.GetPrimAtPath(camera)
        if not prim or not prim.IsA(UsdGeom.Camera):
            have = ", ".join(list_cameras(stage)) or "none"
            raise UsdradError(f"no UsdGeom.Camera at {camera} (cameras: {have})",
                              file=stage_path)
    else:
        paths = list_cameras(stage)
        if not paths:
            return None
        prim = stage.GetPrimAtPath(paths[0])
    gf = UsdGeom.Camera(prim).GetCamera(tc)
    if gf.projection != Gf.Camera.Perspective:
        raise UsdradError("only perspective cameras are supported", file=stage_path,
                          prim=str(prim.GetPath()))
    fr = gf.frustum
    pos = np.array(fr.GetPosition(), np.float64)
    d = np.array(fr.ComputeViewDirection(), np.float64)
    up = np.array(fr.ComputeUpVector(), np.float64)
    vfov = float(gf.GetFieldOfView(Gf.Camera.FOVVertical))
    aspect = float(gf.horizontalAperture / gf.verticalAperture) if gf.verticalAperture else 1.0
    clip = gf.clippingRange
    return CameraView(pos, d / np.linalg.norm(d), up / np.linalg.norm(up), vfov, aspect,
                      (float(clip.min), float(clip.max)), str(prim.GetPath()))


def auto_camera(lo: np.ndarray, hi: np.ndarray, up_axis: str = "Y", vfov: float = 40.0,
                aspect: float = 1.0) -> CameraView:
    """A three-quarter view that fits the bounding box ``lo``..``hi`` (each (3,)).

    The eye looks at the box centre from the front-right-above octant (+x, +up, +depth
    axis), far enough that the bounding sphere fills the narrower field of view.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9)
    up = np.array([0.0, 0.0, 1.0]) if up_axis.upper() == "Z" else np.array([0.0, 1.0, 0.0])
    depth = np.array([0.0, -1.0, 0.0]) if up_axis.upper() == "Z" else np.array([0.0, 0.0, 1.0])
    toward = np.array([1.0, 0.0, 0.0]) * 0.8 + up * 0.6 + depth * 1.0
    toward /= np.linalg.norm(toward)
    half = math.radians(vfov) / 2
    if aspect < 1:
        half = math.atan(math.tan(half) * aspect)
    dist = radius / math.sin(half) * 1.05
    pos = centre + toward * dist
    d = -toward
    right = np.cross(d, up)
    true_up = np.cross(right, d)
    true_up /= np.linalg.norm(true_up)
    return CameraView(pos, d, true_up, vfov, aspect, (dist * 1e-3, dist + 4 * radius), None)


def _plan(scene, settings: dict, level):
    """Per-patch levels and the patches that got elements, as the baker planned them."""
    plan = BakePlan.build(scene, BakeSettings(basis=str(settings.get("basis", "constant")),
                                              level=level))
    if len(plan.bases()) > 1:
        raise UsdradError("cannot read back a bake that mixes bases as one field")
    return plan.level, plan.patches


def field_from_layer(layer: BakeLayer, scene):
    """Rebuild the elements of a uniform bake and its :class:`~usdrad.bases.Field`.

    Parameters
    ----------
    layer : BakeLayer
    scene : Scene
        The source stage read with :func:`usdrad.usd.read.read_stage`.

    Returns
    -------
    elements : mesh.Elements
    vertices : mesh.VertexTable
    field : bases.Field

    Raises
    ------
    UsdradError
        When the layer is not a uniform constant or vertex bake of this scene.
    """
    s = layer.settings
    level = s.get("level")
    if level is None or s.get("refined") or s.get("adaptive"):
        raise UsdradError("only uniform bakes (one --level) can be read back as a field",
                          file=layer.path)
    if s.get("faceClusters"):
        raise UsdradError("a bake with face clusters (written on the source's own topology) "
                          "cannot be read back as a per-element field; bake with --clusters "
                          "off", file=layer.path)
    interp = {p.interpolation for p in layer.baked}
    if len(interp) != 1 or next(iter(interp)) not in ("uniform", "vertex"):
        raise UsdradError(f"cannot read back a {', '.join(sorted(map(str, interp)))} bake as a "
                          "field (uniform and vertex only)", file=layer.path)
    interp = next(iter(interp))
    levels, patches = _plan(scene, s, level if level == "auto" else int(level))
    el = mesh.uniform(scene, levels, patches)
    vt = mesh.vertices(scene, el)
    m = len(el) if interp == "uniform" else vt.n
    ids = np.arange(m, dtype=np.float64)[:, None]
    values = np.full((m, 3), np.nan)
    stderr = np.full((m, 3), np.nan)
    by_path = {p.path: p for p in layer.baked}
    for out in prim_outputs(scene, el, vt, ids, ids, interp):
        got = by_path.get(out.path)
        if got is None:
            raise UsdradError(f"the bake has no radiosity for {out.path}", file=layer.path)
        if got.counts.shape != out.counts.shape or np.any(got.counts != out.counts) or \
                got.points_local.shape != out.points.shape or \
                not np.allclose(got.points_local, out.points,
                                atol=1e-4 * scene.diagonal, rtol=0):
            raise UsdradError(f"topology of {out.path} does not match a level-{level} mesh of "
                              "the stage (was the stage edited after the bake?)",
                              file=layer.path)
        rows = out.radiosity[:, 0].astype(np.int64)
        for name, arr in (("primvars:radiosity", got.radiosity),
                          ("primvars:radiosity:stderr", got.stderr)):
            if arr is not None and len(arr) != len(rows):
                raise UsdradError(f"{name} has {len(arr)} values but its {interp} topology "
                                  f"needs {len(rows)}", file=layer.path, prim=out.path)
        if not np.all(np.isfinite(got.radiosity)):
            raise UsdradError("primvars:radiosity holds NaN or infinite values",
                              file=layer.path, prim=out.path)
        # display faces of curved prims: only written values that are the bake's own
        copy = _copies(out)
        values[out.value_source[copy] if out.value_source is not None else rows] = \
            got.radiosity[copy]
        stderr[out.value_source[copy] if out.value_source is not None else rows] = \
            got.stderr[copy] if got.stderr is not None else np.nan
    if np.isnan(values).any():
        raise UsdradError("the bake does not cover every element of the stage",
                          file=layer.path)
    return el, vt, nodal_field(values, stderr, interp)


def _copies(out) -> slice | np.ndarray:
    """Which written values of a prim output are copies of the bake's values: (n,) bool, or
    all of them (a slice) where the output is the element mesh itself."""
    return slice(None) if out.value_source is None else out.value_source >= 0


def irradiance_from_layer(layer: BakeLayer, scene, el, vt,
                          name: str = "irradiance") -> np.ndarray | None:
    """``primvars:<name>`` (``irradiance``; ``irradiance:back``, ``radiosity:back`` of
    double-sided prims) of a uniform bake laid out like :func:`field_from_layer`'s field:
    (M, 3), NaN on prims that carry none; None when no prim carries it."""
    baked = [p for p in layer.baked if name in p.primvars]
    if not baked:
        return None
    interp = baked[0].primvars[name][1]
    m = len(el) if interp == "uniform" else vt.n
    ids = np.arange(m, dtype=np.float64)[:, None]
    out = np.full((m, 3), np.nan)
    by_path = {p.path: p for p in baked}
    for o in prim_outputs(scene, el, vt, ids, ids, interp):
        got = by_path.get(o.path)
        vals = got.primvars[name][0].reshape(-1, 3) if got is not None and \
            got.primvars[name][0].size % 3 == 0 else None
        if vals is not None and len(vals) == len(o.radiosity):
            copy = _copies(o)
            out[o.value_source[copy] if o.value_source is not None else
                o.radiosity[:, 0].astype(np.int64)] = vals[copy]
    return out
