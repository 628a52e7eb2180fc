"""Reading a USD stage into a plain-numpy :class:`~usdrad.scene.Scene` (pxr stays here).

Every visible, renderable ``UsdGeom.Mesh`` (instance proxies included, each instance with its
own transform) becomes patches: triangles and convex quads directly, other polygons by ear
clipping. Albedo and emission come from the bound UsdPreviewSurface (per-face GeomSubsets
too), else ``primvars:displayColor``, else the spec fallback 0.18. UsdLux Rect, Disk and
Sphere lights become analytic emitters. Anything else that renders is named once in a warning.
"""

from __future__ import annotations

import os
from collections import defaultdict

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import UsdradError
from .lights import usdlux_radiance
from .scene import QUAD, TRI, DiskLight, DistantLight, DomeLight, PrimInfo, RectLight, Scene, SphereLight
from .schema import prim_settings
from .schema import register as register_schema

FALLBACK_ALBEDO = 0.18
CREASE_DEGREES = 30.0


def open_stage(path: str):
    """Open a stage read-only, turning every way it can fail into one clear line."""
    from pxr import Sdf, Tf, Usd

    register_schema()

    if not os.path.exists(path):
        raise UsdradError("no such file", file=path)
    if os.path.isdir(path):
        raise UsdradError("is a directory, not a USD file", file=path)
    if not os.access(path, os.R_OK):
        raise UsdradError("file is not readable (permission denied)", file=path)
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot parse USD: {msg}", file=path, prim=prim) from None
    if layer is None:
        raise UsdradError("cannot open as a USD layer", file=path)
    try:
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        msg, prim = tf_message(exc, path)
        raise UsdradError(f"cannot compose stage: {msg}", file=path, prim=prim) from None
    return stage


def tf_message(exc: Exception, path: str) -> tuple[str, str | None]:
    """(message, prim) from a Tf.ErrorException: the first error's commentary without C++
    namespaces or the file's own path, and the prim it names, if any."""
    import re

    text = str(exc).strip()
    m = re.search(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?:Error in|$)", text,
                  re.S)
    msg = (m.group(1) if m else text.splitlines()[0] if text else type(exc).__name__).strip()
    msg = re.sub(r"pxrInternal_v\w+?__pxrReserved__::", "", msg)
    for p in (os.path.abspath(path), path):
        msg = msg.replace(p + ":", "line ", 1) if msg.startswith(p + ":") else msg
    msg = re.sub(r"^line (\d+):(\d+): ", r"line \1, column \2: ", msg)
    prim = re.search(r"in <(/[^>.]*)", msg)
    return " ".join(msg.split())[:300], prim.group(1) if prim else None


def _matrix(gf) -> np.ndarray:
    return np.array(gf, dtype=np.float64).reshape(4, 4)


def _xform_points(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Row-vector convention of Gf: ``[p, 1] @ M``."""
    return p @ m[:3, :3] + m[3, :3]


def _xform_dirs(d: np.ndarray, m: np.ndarray) -> np.ndarray:
    return d @ m[:3, :3]


class _Warnings:
    def __init__(self, path: str):
        self.path = path
        self.lines: list[str] = []
        self._seen: dict[str, list[str]] = defaultdict(list)

    def once(self, kind: str, prim: str, message: str) -> None:
        """Record a warning the first time ``kind`` occurs; count later ones."""
        self._seen[kind].append(prim)
        if len(self._seen[kind]) == 1:
            self.lines.append(f"{self.path}:{prim}: {message}")

    def finish(self) -> list[str]:
        out = list(self.lines)
        for kind, prims in self._seen.items():
            if len(prims) > 1:
                out.append(f"{self.path}: ({kind}: {len(prims) - 1} more prims like the above)")
        return out


def _input_value(shader, name, warn: _Warnings, prim_path: str):
    """Constant value of a shader input; None when unauthored or driven by a texture."""
    inp = shader.GetInput(name)
    if not inp:
        return None
    if inp.HasConnectedSource():
        attrs = inp.GetValueProducingAttributes()
        for a in attrs:
            from pxr import UsdShade

            if UsdShade.Input.IsInput(a):
                v = a.Get()
                if v is not None:
                    return v
        warn.once("texture", prim_path,
                  f"{name} of {shader.GetPath()} is connected to a shading network; "
                  "usdrad bakes constant colours only and uses its constant value or fallback")
        return inp.Get()
    return inp.Get()


def _material_colors(material, warn: _Warnings, prim_path: str):
    """(albedo (3,), emitted radiance (3,)) of a bound material, or None without a surface.

    The scene stores exitance (pi times radiance); callers convert."""
    from pxr import UsdShade

    if not material:
        return None
    shader = None
    for ctx in ("", "mtlx", "ri"):
        src = material.ComputeSurfaceSource(ctx)
        if src and src[0]:
            shader = src[0]
            break
    if shader is None:
        return None
    shader = UsdShade.Shader(shader.GetPrim())
    sid = shader.GetIdAttr().Get() or ""
    if sid == "UsdPreviewSurface":
        diffuse = _input_value(shader, "diffuseColor", warn, prim_path)
        emissive = _input_value(shader, "emissiveColor", warn, prim_path)
        albedo = np.array(diffuse if diffuse is not None else (FALLBACK_ALBEDO,) * 3, float)
        emission = np.array(emissive if emissive is not None else (0.0, 0.0, 0.0), float)
        return albedo, emission
    if sid.startswith("ND_standard_surface"):
        base = _input_value(shader, "base", warn, prim_path)
        color = _input_value(shader, "base_color", warn, prim_path)
        em = _input_value(shader, "emission", warn, prim_path)
        emc = _input_value(shader, "emission_color", warn, prim_path)
        albedo = (1.0 if base is None else float(base)) * np.array(
            color if color is not None else (0.8, 0.8, 0.8), float)
        emission = (0.0 if em is None else float(em)) * np.array(
            emc if emc is not None else (1.0, 1.0, 1.0), float)
        return albedo, emission
    warn.once("shader", prim_path, f"surface shader {shader.GetPath()} ({sid or 'no id'}) is not "
              "UsdPreviewSurface; using displayColor or the 0.18 fallback")
    return None


def _rgb(values, bad) -> str:
    """The first offending colour of (3,) or (F, 3) ``values`` as ``(r, g, b)``."""
    v = np.atleast_2d(values)[np.flatnonzero(np.any(np.atleast_2d(bad), axis=1))[0]]
    return "(" + ", ".join(f"{float(x):.4g}" for x in v) + ")"


def _check_colors(albedo, emission, where: str, path: str, prim: str):
    if not (np.all(np.isfinite(albedo)) and np.all(np.isfinite(emission))):
        raise UsdradError(f"{where}: colour is NaN or infinite", file=path, prim=prim)
    if np.any(albedo >= 1):
        raise UsdradError(f"{where}: albedo {_rgb(albedo, albedo >= 1)} lies outside [0, 1) "
                          "(rho >= 1 never converges)", file=path, prim=prim)
    if np.any(albedo < 0):
        raise UsdradError(f"{where}: albedo {_rgb(albedo, albedo < 0)} lies outside [0, 1) "
                          "(a negative reflectance)", file=path, prim=prim)
    if np.any(emission < 0):
        raise UsdradError(f"{where}: negative emission {_rgb(emission, emission < 0)}",
                          file=path, prim=prim)


def _display_color(mesh, nfaces, counts, time):
    """Per-face albedo from primvars:displayColor: (F, 3) or None."""
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("displayColor")
    if not pv or not pv.HasAuthoredValue():
        return None
    val = pv.ComputeFlattened(time)
    if val is None or len(val) == 0:
        return None
    val = np.array(val, dtype=np.float64).reshape(-1, 3)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.constant or len(val) == 1:
        return np.repeat(val[:1], nfaces, axis=0)
    if interp == UsdGeom.Tokens.uniform and len(val) == nfaces:
        return val
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    if interp == UsdGeom.Tokens.faceVarying and len(val) == len(indices):
        corner_vals = val
    elif len(val) > indices.max(initial=-1):
        corner_vals = val[indices]
    else:
        return None
    sums = np.add.reduceat(corner_vals, offsets[:-1], axis=0) if len(indices) else val[:0]
    return sums / np.maximum(counts, 1)[:, None]


def _ear_clip(p2: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate a simple polygon given counter-clockwise 2D points (n, 2)."""
    idx = list(range(len(p2)))
    tris = []

    def area2(a, b, c):
        return (p2[b, 0] - p2[a, 0]) * (p2[c, 1] - p2[a, 1]) - (p2[c, 0] - p2[a, 0]) * (
            p2[b, 1] - p2[a, 1])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(p2) ** 2:
        guard += 1
        n = len(idx)
        clipped = False
        for i in range(n):
            a, b, c = idx[(i - 1) % n], idx[i], idx[(i + 1) % n]
            if area2(a, b, c) <= 0:
                continue
            inside = False
            for j in idx:
                if j in (a, b, c):
                    continue
                if area2(a, b, j) >= 0 and area2(b, c, j) >= 0 and area2(c, a, j) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((a, b, c))
                idx.pop(i)
                clipped = True
                break
        if not clipped:
            break
    if len(idx) == 3 and area2(*idx) > 0:
        tris.append(tuple(idx))
    return tris


def _polygon_patches(pw: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangles (corner indices) covering a polygon of world points (n, 3)."""
    n = len(pw)
    nrm = np.zeros(3)
    for i in range(n):
        a, b = pw[i], pw[(i + 1) % n]
        nrm += np.array([(a[1] - b[1]) * (a[2] + b[2]), (a[2] - b[2]) * (a[0] + b[0]),
                         (a[0] - b[0]) * (a[1] + b[1])])
    ln = np.linalg.norm(nrm)
    if ln <= 0:
        return []
    nrm /= ln
    t = np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0])
    t /= np.linalg.norm(t)
    b = np.cross(nrm, t)
    p2 = np.stack([(pw - pw[0]) @ t, (pw - pw[0]) @ b], 1)
    # drop repeated points, which ear clipping cannot use
    scale = max(np.ptp(p2, axis=0).max(), 1e-300)
    keep = [i for i in range(n) if np.linalg.norm(p2[i] - p2[(i + 1) % n]) > 1e-12 * scale]
    if len(keep) < 3:
        return []
    tris = _ear_clip(p2[keep])
    return [(keep[a], keep[b], keep[c]) for a, b, c in tris]


class _Builder:
    """Accumulates patches of all prims."""

    def __init__(self):
        self.cols = defaultdict(list)
        self.prims: list[PrimInfo] = []
        self.skipped = 0
        self.group_base = 0

    def add(self, **arrays):
        for k, v in arrays.items():
            self.cols[k].append(v)

    def scene(self, **kw) -> Scene:
        def cat(k, shape, dtype):
            parts = self.cols.get(k)
            return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

        return Scene(
            kind=cat("kind", (0,), np.int8), corners=cat("corners", (0, 4, 3), np.float64),
            corners_local=cat("corners_local", (0, 4, 3), np.float64),
            sign=cat("sign", (0,), np.float64), albedo=cat("albedo", (0, 3), np.float64),
            emission=cat("emission", (0, 3), np.float64), prim=cat("prim", (0,), np.int32),
            face=cat("face", (0,), np.int32), points=cat("points", (0, 4), np.int64),
            fvert=cat("fvert", (0, 4), np.int64), group=cat("group", (0,), np.int64),
            prims=self.prims, skipped_faces=self.skipped, **kw)


def _smoothing_groups(points: np.ndarray, kind: np.ndarray, normal: np.ndarray,
                      albedo: np.ndarray, emission: np.ndarray) -> np.ndarray:
    """Connected components of patches joined across shared edges that are smooth.

    Two patches join when they share an edge (two source points), their normals differ by
    less than the crease angle and their materials match. Returns (P,) labels.
    """
    p = points.shape[0]
    if p == 0:
        return np.zeros(0, np.int64)
    nv = np.where(kind == QUAD, 4, 3)
    rows, ea, eb = [], [], []
    for k in range(4):
        m = k < nv
        r = np.flatnonzero(m)
        a = points[r, k]
        b = points[r, (k + 1) % nv[r]]
        rows.append(r)
        ea.append(np.minimum(a, b))
        eb.append(np.maximum(a, b))
    rows, ea, eb = np.concatenate(rows), np.concatenate(ea), np.concatenate(eb)
    order = np.lexsort((eb, ea))
    rows, ea, eb = rows[order], ea[order], eb[order]
    same = (ea[1:] == ea[:-1]) & (eb[1:] == eb[:-1])
    i, j = rows[:-1][same], rows[1:][same]
    cos_crease = np.cos(np.radians(CREASE_DEGREES))
    ok = (np.einsum("ij,ij->i", normal[i], normal[j]) > cos_crease)
    ok &= np.all(albedo[i] == albedo[j], axis=1) & np.all(emission[i] == emission[j], axis=1)
    adj = coo_matrix((np.ones(int(ok.sum())), (i[ok], j[ok])), shape=(p, p))
    return connected_components(adj, directed=False)[1].astype(np.int64)


def _xform_varying(prim) -> bool:
    """Whether the prim's world transform may change over time (its ancestors' included)."""
    from pxr import UsdGeom

    while prim and not prim.IsPseudoRoot():
        xf = UsdGeom.Xformable(prim)
        if xf:
            if xf.TransformMightBeTimeVarying():
                return True
            if xf.GetResetXformStack():
                return False
        prim = prim.GetParent()
    return False


def _check_topology(counts, indices, offsets, active, warn: _Warnings, prim: str) -> None:
    """Warn about non-manifold edges and inconsistent winding; both are baked as they are.

    Each face is a patch lit on its own front side, so neither breaks the bake: a flipped
    face is baked facing the other way (and its back is black to the rest of the scene)."""
    f = np.flatnonzero(active & (counts >= 3))
    if f.size == 0:
        return
    n = counts[f]
    start = np.repeat(offsets[f], n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    a = indices[start + k]
    b = indices[start + (k + 1) % np.repeat(n, n)]
    keep = a != b
    a, b = a[keep], b[keep]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(indices.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    key, forward = key[order], (a < b)[order]
    uniq, first, uses = np.unique(key, return_index=True, return_counts=True)
    nonmanifold = int(np.sum(uses > 2))
    pair = first[uses == 2]
    flipped = int(np.sum(forward[pair] == forward[pair + 1]))
    if nonmanifold:
        warn.once("non-manifold", prim, f"{nonmanifold} edges are shared by more than two faces "
                  "(non-manifold); baked as is, each face on its own")
    if flipped:
        warn.once("winding", prim, f"{flipped} edges join faces of opposite winding (inconsistent "
                  "orientation); each face is baked on its own front side")


def _read_mesh(b: _Builder, prim, path: str, time, warn: _Warnings, bake: bool,
               instance_root: str | None, xform: np.ndarray | None = None,
               out_path: str | None = None, settings: dict | None = None):
    """Patches of one mesh. ``xform`` (4, 4) replaces its local-to-world transform and
    ``out_path`` its path in the output (PointInstancer instances)."""
    from pxr import UsdGeom, UsdShade

    mesh = UsdGeom.Mesh(prim)
    ppath = out_path or str(prim.GetPath())
    pts = mesh.GetPointsAttr().Get(time)
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    if pts is None or counts is None or indices is None or len(counts) == 0:
        warn.once("empty-mesh", ppath, "mesh has no points or faces; skipped")
        return
    pts = np.array(pts, dtype=np.float64).reshape(-1, 3)
    counts = np.array(counts, dtype=np.int64)
    indices = np.array(indices, dtype=np.int64)
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise UsdradError(f"point {bad} is NaN or infinite", file=path, prim=ppath)
    if counts.sum() != len(indices) or np.any(counts < 0):
        raise UsdradError(f"faceVertexCounts sum to {int(counts.sum())} but there are "
                          f"{len(indices)} faceVertexIndices", file=path, prim=ppath)
    if len(indices) and indices.min() < 0:
        raise UsdradError(f"faceVertexIndices hold a negative index {int(indices.min())}",
                          file=path, prim=ppath)
    if len(indices) and indices.max() >= len(pts):
        raise UsdradError(f"faceVertexIndices reach point {int(indices.max())} but the mesh has "
                          f"{len(pts)} points", file=path, prim=ppath)
    if any(a.ValueMightBeTimeVarying() for a in (
            mesh.GetPointsAttr(), mesh.GetFaceVertexCountsAttr(),
            mesh.GetFaceVertexIndicesAttr())) or (xform is None and _xform_varying(prim)):
        warn.once("animated", ppath, "topology, points or transform are time-varying; baking "
                  "at one time code (the bake layer's values win over the animation)")
    nfaces = len(counts)
    holes = np.array(mesh.GetHoleIndicesAttr().Get(time) or [], dtype=np.int64)
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    double_sided = bool(mesh.GetDoubleSidedAttr().Get(time))
    m = _matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)) if xform is None \
        else xform
    sign = -1.0 if left else 1.0
    if np.linalg.det(m[:3, :3]) < 0:
        sign = -sign
    pw = _xform_points(pts, m)

    # materials per face
    albedo = np.full((nfaces, 3), FALLBACK_ALBEDO)
    emission = np.zeros((nfaces, 3))
    disp = _display_color(mesh, nfaces, counts, time)
    if disp is not None:
        albedo[:] = disp
    binding = UsdShade.MaterialBindingAPI(prim)
    mat = binding.ComputeBoundMaterial()[0]
    colors = _material_colors(mat, warn, ppath)
    if colors is not None:
        _check_colors(*colors, f"material {mat.GetPath()}", path, ppath)
        albedo[:], emission[:] = colors[0], np.pi * colors[1]
    for subset in binding.GetMaterialBindSubsets():
        smat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
        scol = _material_colors(smat, warn, ppath)
        if scol is None:
            continue
        _check_colors(*scol, f"material {smat.GetPath()}", path, str(subset.GetPath()))
        faces = np.array(subset.GetIndicesAttr().Get(time) or [], dtype=np.int64)
        faces = faces[(faces >= 0) & (faces < nfaces)]
        albedo[faces], emission[faces] = scol[0], np.pi * scol[1]
    if disp is not None and colors is None:
        _check_colors(albedo, emission, "primvars:displayColor", path, ppath)

    offsets = np.concatenate([[0], np.cumsum(counts)])
    active = np.ones(nfaces, bool)
    active[holes[(holes >= 0) & (holes < nfaces)]] = False
    _check_topology(counts, indices, offsets, active, warn, ppath)
    prim_index = len(b.prims)

    kinds, corner_fv = [], []   # per patch: kind, 4 face-vertex offsets (absolute)
    faces_of = []
    # triangles
    tri_f = np.flatnonzero(active & (counts == 3))
    if tri_f.size:
        fv = offsets[tri_f][:, None] + np.array([0, 1, 2, 2])
        kinds.append(np.full(tri_f.size, TRI))
        corner_fv.append(fv)
        faces_of.append(tri_f)
    # quads that are convex (the bilinear map keeps its orientation at every corner)
    quad_f = np.flatnonzero(active & (counts == 4))
    poly_f = list(np.flatnonzero(active & (counts > 4)))
    if quad_f.size:
        fv = offsets[quad_f][:, None] + np.arange(4)
        q = pw[indices[fv]]
        nrm = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 1])
        good = np.ones(quad_f.size, bool)
        for k in range(4):
            cn = np.cross(q[:, (k + 1) % 4] - q[:, k], q[:, (k - 1) % 4] - q[:, k])
            good &= np.einsum("ij,ij->i", cn, nrm) > 1e-12 * np.einsum("ij,ij->i", nrm, nrm)
        kinds.append(np.full(int(good.sum()), QUAD))
        corner_fv.append(fv[good])
        faces_of.append(quad_f[good])
        poly_f += list(quad_f[~good])
    # everything else by ear clipping
    extra_fv, extra_faces = [], []
    for f in sorted(poly_f):
        base = offsets[f]
        for a, bb, c in _polygon_patches(pw[indices[base: base + counts[f]]]):
            extra_fv.append([base + a, base + bb, base + c, base + c])
            extra_faces.append(f)
    if extra_fv:
        kinds.append(np.full(len(extra_fv), TRI))
        corner_fv.append(np.array(extra_fv, dtype=np.int64))
        faces_of.append(np.array(extra_faces, dtype=np.int64))
    if not kinds:
        warn.once("no-faces", ppath, "mesh has no usable faces; skipped")
        return
    kind = np.concatenate(kinds).astype(np.int8)
    fvert = np.concatenate(corner_fv).astype(np.int64)
    face = np.concatenate(faces_of).astype(np.int64)
    point_ids = indices[fvert]
    corners_local = pts[point_ids]
    corners = pw[point_ids]

    # degenerate patches (zero area) are dropped and counted
    is_q = (kind == QUAD)[:, None]
    pnrm = np.where(is_q, np.cross(corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 1]),
                    np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    area2 = np.linalg.norm(pnrm, axis=1)
    scale = max(float(np.ptp(pw, axis=0).max()), 1e-300)
    ok = area2 > 1e-12 * scale * scale
    kept = np.zeros(active.size, bool)
    kept[face[ok]] = True   # (a mask, not setdiff1d: 1.2 s of sorting at a million faces)
    n_bad_faces = int(np.count_nonzero(active & ~kept))
    b.skipped += n_bad_faces
    if not np.any(ok):
        warn.once("no-faces", ppath, f"all {n_bad_faces} faces are degenerate or zero-area; "
                  "mesh skipped")
        return
    if n_bad_faces:
        warn.once("degenerate", ppath, f"{n_bad_faces} degenerate or zero-area faces skipped")
    kind, fvert, face, point_ids, corners_local, corners = (
        x[ok] for x in (kind, fvert, face, point_ids, corners_local, corners))
    pnrm = pnrm[ok] * sign
    pnrm /= np.linalg.norm(pnrm, axis=1, keepdims=True)
    groups = _smoothing_groups(point_ids, kind, pnrm, albedo[face], emission[face])
    point_ids = np.where((kind == TRI)[:, None] & (np.arange(4) == 3)[None], -1, point_ids)
    fv_rel = fvert.copy()
    fv_rel[kind == TRI, 3] = -1
    b.add(kind=kind, corners=corners, corners_local=corners_local,
          sign=np.full(kind.size, sign), albedo=albedo[face], emission=emission[face],
          prim=np.full(kind.size, prim_index), face=face, points=point_ids, fvert=fv_rel,
          group=groups + b.group_base)
    b.group_base += int(groups.max()) + 1
    b.prims.append(PrimInfo(ppath, nfaces, bake=bake, instance_root=instance_root,
                            double_sided=double_sided, settings=dict(settings or {})))
    if double_sided:
        warn.once("double-sided", ppath, "mesh is doubleSided; usdrad bakes the front side only "
                  "(the back is treated as black)")


def _light(prim, path: str, time, warn: _Warnings, area_scale: float):
    from pxr import UsdGeom, UsdLux

    ppath = str(prim.GetPath())
    m = _matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    lt = UsdLux.LightAPI(prim)

    def get(attr, default):
        v = attr.Get(time) if attr else None
        return default if v is None else v

    intensity = float(get(lt.GetIntensityAttr(), 1.0))
    exposure = float(get(lt.GetExposureAttr(), 0.0))
    color = np.array(get(lt.GetColorAttr(), (1.0, 1.0, 1.0)), float)
    normalize = bool(get(lt.GetNormalizeAttr(), False))
    diffuse = float(get(lt.GetDiffuseAttr(), 1.0))
    temp = None
    if bool(get(lt.GetEnableColorTemperatureAttr(), False)):
        temp = float(get(lt.GetColorTemperatureAttr(), 6500.0))
    if not (np.isfinite(intensity) and np.isfinite(exposure) and np.all(np.isfinite(color))):
        raise UsdradError("light intensity, exposure or color is NaN or infinite", file=path,
                          prim=ppath)
    if intensity < 0 or np.any(color < 0):
        raise UsdradError("negative light intensity or color", file=path, prim=ppath)
    inv_t = np.linalg.inv(m[:3, :3]).T
    centre = _xform_points(np.zeros((1, 3)), m)[0]

    def emit_normal():
        n = np.array([0.0, 0.0, -1.0]) @ inv_t  # normals transform by M^-T
        return n / np.linalg.norm(n)

    if prim.IsA(UsdLux.DistantLight):
        angle = float(get(UsdLux.DistantLight(prim).GetAngleAttr(), 0.53))
        cos_half = float(np.cos(np.radians(np.clip(angle, 1e-4, 360.0)) / 2))
        emit = _xform_dirs(np.array([[0.0, 0.0, -1.0]]), m)[0]
        solid = 2 * np.pi * (1 - cos_half)
        # normalize divides by the disk's solid angle: intensity becomes normal irradiance
        rad = usdlux_radiance(intensity, exposure, color, normalize, solid, temp, diffuse)
        return DistantLight(ppath, -emit / np.linalg.norm(emit), cos_half, rad)
    if prim.IsA(UsdLux.DomeLight):
        if UsdLux.DomeLight(prim).GetTextureFileAttr().Get(time):
            warn.once("dome-texture", ppath, "DomeLight texture ignored: usdrad lights with its "
                      "constant colour and intensity")
        return DomeLight(ppath, usdlux_radiance(intensity, exposure, color, False, 1.0, temp,
                                                diffuse))
    if prim.IsA(UsdLux.RectLight):
        rl = UsdLux.RectLight(prim)
        w = float(get(rl.GetWidthAttr(), 1.0))
        h = float(get(rl.GetHeightAttr(), 1.0))
        au = _xform_dirs(np.array([[w / 2, 0, 0]]), m)[0]
        av = _xform_dirs(np.array([[0, h / 2, 0]]), m)[0]
        area = 4 * np.linalg.norm(np.cross(au, av))
        if rl.GetTextureFileAttr().Get(time):
            warn.once("light-texture", ppath, "RectLight texture ignored (uniform radiance used)")
        rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
        return RectLight(ppath, centre, au, av, emit_normal(), rad)
    if prim.IsA(UsdLux.DiskLight):
        dl = UsdLux.DiskLight(prim)
        r = float(get(dl.GetRadiusAttr(), 0.5))
        au = _xform_dirs(np.array([[r, 0, 0]]), m)[0]
        av = _xform_dirs(np.array([[0, r, 0]]), m)[0]
        area = np.pi * np.linalg.norm(np.cross(au, av))
        rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
        return DiskLight(ppath, centre, au, av, emit_normal(), rad)
    sl = UsdLux.SphereLight(prim)
    if bool(get(sl.GetTreatAsPointAttr(), False)):
        warn.once("point-light", ppath, "SphereLight with treatAsPoint is a point light, which "
                  "usdrad does not support; skipped")
        return None
    r = float(get(sl.GetRadiusAttr(), 0.5))
    scale = abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)
    radius = r * scale
    area = 4 * np.pi * radius**2
    rad = usdlux_radiance(intensity, exposure, color, normalize, area * area_scale, temp, diffuse)
    return SphereLight(ppath, centre, radius, rad)


def _instance_root(prim) -> str | None:
    """Path of the instance an instance proxy belongs to (None for ordinary prims)."""
    if not prim.IsInstanceProxy():
        return None
    anc = prim.GetParent()
    while anc and not anc.IsInstance():
        anc = anc.GetParent()
    return str(anc.GetPath()) if anc else None


def _prototype_roots(stage) -> list[str]:
    """Prototype paths of every PointInstancer: read through their instancer, not as prims."""
    from pxr import Usd, UsdGeom

    roots = []
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.PointInstancer):
            roots += [str(t) for t in UsdGeom.PointInstancer(prim).GetPrototypesRel()
                      .GetForwardedTargets()]
    return roots


def _prototype_meshes(root, tc) -> list:
    """Renderable meshes of a prototype (class and over prims included, as instancers use
    them); visibility and purpose are taken relative to the prototype root."""
    from pxr import Usd, UsdGeom

    out = []
    it = iter(Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded)))
    for p in it:
        img = UsdGeom.Imageable(p)
        if img and (img.GetVisibilityAttr().Get(tc) == UsdGeom.Tokens.invisible or
                    img.GetPurposeAttr().Get() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)):
            it.PruneChildren()
            continue
        if p.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()   # nested instancers are not read
        elif p.IsA(UsdGeom.Mesh):
            out.append(p)
    return out


def _read_instancer(b: _Builder, prim, path: str, tc, warn: _Warnings, expand: bool) -> None:
    """Every instance of a PointInstancer: occluders (traced, not written) unless ``expand``.

    An expanded instance is baked at ``<instancer>_usdradExpanded/<prototype>_<index>``: the
    writer defines that prim as a reference to the prototype with the instance's transform
    and hides the instancer, so the baked copies replace the instances."""
    from pxr import Sdf, UsdGeom

    pi = UsdGeom.PointInstancer(prim)
    ppath = str(prim.GetPath())
    stage = prim.GetStage()
    targets = [str(t) for t in pi.GetPrototypesRel().GetForwardedTargets()]
    xfs = pi.ComputeInstanceTransformsAtTime(tc, tc, UsdGeom.PointInstancer.IncludeProtoXform,
                                             UsdGeom.PointInstancer.IgnoreMask) or []
    proto = np.array(pi.GetProtoIndicesAttr().Get(tc) or [], np.int64)[:len(xfs)]
    mask = np.array(pi.ComputeMaskAtTime(tc) or [True] * len(proto), bool)
    varying = any(a.ValueMightBeTimeVarying() for a in (
        pi.GetPositionsAttr(), pi.GetOrientationsAttr(), pi.GetScalesAttr(),
        pi.GetProtoIndicesAttr())) or _xform_varying(prim)
    if varying:
        warn.once("animated", ppath, "instance transforms are time-varying; baking at one time "
                  "code (the bake layer's values win over the animation)")
    if not expand:
        warn.once("pointinstancer", ppath, f"{int(mask.sum())} PointInstancer instances are "
                  "occluders only (traced, not baked); --expand-instancers bakes them")
    pi_world = _matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(tc))
    container = str(Sdf.Path(ppath).GetParentPath().AppendChild(prim.GetName() + "_usdradExpanded"))
    for k, target in enumerate(targets):
        root = stage.GetPrimAtPath(target)
        if not root:
            warn.once("prototype", ppath, f"prototype {target} does not exist; skipped")
            continue
        meshes = _prototype_meshes(root, tc)
        inv_root = np.linalg.inv(_matrix(UsdGeom.XformCache(tc).GetLocalToWorldTransform(root)))
        rel = [_matrix(UsdGeom.Xformable(m).ComputeLocalToWorldTransform(tc)) @ inv_root
               for m in meshes]
        for i in np.flatnonzero((proto == k) & mask):
            mi = _matrix(xfs[int(i)])
            inst = f"{container}/{root.GetName()}_{i}"
            for m, r in zip(meshes, rel):
                out = inst + str(m.GetPath())[len(target):]
                settings = {"expand": {"instancer": ppath, "container": container,
                                       "instancer_xform": pi_world, "instance": inst,
                                       "prototype": target, "xform": mi,
                                       "xformable": root.IsA(UsdGeom.Xformable)}} \
                    if expand else None
                _read_mesh(b, m, path, tc, warn, expand, _instance_root(prim) if expand else None,
                           xform=r @ mi @ pi_world, out_path=out if expand else None,
                           settings=settings)


def read_stage(path: str, time: float | None = None, stage=None,
               expand_instancers: bool = False) -> Scene:
    """Read every mesh and light of a stage.

    Parameters
    ----------
    path : str
        The stage's root layer.
    time : float, optional
        Time code to read (default: the stage's default time).
    stage : Usd.Stage, optional
        An already opened stage for ``path``.
    expand_instancers : bool
        Bake every PointInstancer instance as its own geometry; by default instances are
        occluders only (they shadow and reflect light but nothing is written for them).

    Raises
    ------
    UsdradError
        For anything wrong with the input, naming the file and prim.
    """
    from pxr import Usd, UsdGeom, UsdLux

    stage = stage or open_stage(path)
    tc = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    warn = _Warnings(path)
    b = _Builder()
    lights = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    # normalize divides by area in square metres when the stage states its units
    area_scale = mpu**2 if UsdGeom.StageHasAuthoredMetersPerUnit(stage) else 1.0
    up = UsdGeom.GetStageUpAxis(stage)
    proto_roots = _prototype_roots(stage)
    instancers = []
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        purpose = img.ComputePurpose()
        if purpose in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            it.PruneChildren()
            continue
        spath = str(prim.GetPath())
        if any(spath == r or spath.startswith(r + "/") for r in proto_roots):
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            instancers.append(prim)
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Mesh):
            settings = prim_settings(prim)
            _read_mesh(b, prim, path, tc, warn, bool(settings.get("bake", True)),
                       _instance_root(prim), settings=settings)
        elif any(prim.IsA(t) for t in (UsdLux.RectLight, UsdLux.DiskLight, UsdLux.SphereLight,
                                        UsdLux.DistantLight, UsdLux.DomeLight)):
            lt = _light(prim, path, tc, warn, area_scale)
            if lt is not None:
                lights.append(lt)
        elif prim.HasAPI(UsdLux.LightAPI) or prim.IsA(UsdLux.BoundableLightBase) or \
                prim.IsA(UsdLux.NonboundableLightBase):
            warn.once(f"light:{prim.GetTypeName()}", spath,
                      f"{prim.GetTypeName()} is not supported (Rect, Disk, Sphere, Distant and "
                      "Dome lights are); "
                      "skipped")
        elif prim.IsA(UsdGeom.Gprim):
            warn.once(f"gprim:{prim.GetTypeName()}", spath,
                      f"{prim.GetTypeName()} is not supported (only Mesh is baked); skipped")
    for prim in instancers:
        _read_instancer(b, prim, path, tc, warn, expand_instancers)
    scene = b.scene(lights=lights, source=path, time=time, meters_per_unit=mpu, up_axis=str(up))
    scene.warnings = warn.finish()
    if not stage.GetPseudoRoot().GetChildren():
        raise UsdradError("stage is empty (it defines no prims)", file=path)
    if not any(p.bake for p in scene.prims):
        others = [f"{k[6:]} at {v[0]}" for k, v in warn._seen.items() if k.startswith("gprim:")]
        raise UsdradError("no visible UsdGeom.Mesh prims to bake" + (
            " (PointInstancer instances are occluders only; --expand-instancers bakes them)"
            if scene.prims else f" (found only {', '.join(others)}: not supported)"
            if others else ""), file=path)
    if not scene.has_emitters():
        raise UsdradError("no emitters: add an emissive material (emissiveColor) or a UsdLux "
                          "Rect, Disk, Sphere, Distant or Dome light; nothing would be lit",
                          file=path)
    return scene
