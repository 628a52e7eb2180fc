"""Reference subdivision for tests: uniform Catmull-Clark refinement of a whole mesh, with
the limit point of every refined vertex placed at its patch's dyadic (u,v), independent of
the adaptive patch trees (it shares only the one-step rules of ``usdrad.surface.catmark``)."""

from __future__ import annotations

import numpy as np

from usdrad.surface.catmark import limit_rows, refine
from usdrad.surface.halfedge import Mesh


def cube_mesh() -> tuple[Mesh, np.ndarray]:
    """The cube [-1, 1]^3 as six outward quads: (mesh, points (8, 3))."""
    pts = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)

    def i(x, y, z):
        return (x > 0) * 4 + (y > 0) * 2 + (z > 0)

    faces = [[i(-1, -1, -1), i(-1, 1, -1), i(1, 1, -1), i(1, -1, -1)],
             [i(-1, -1, 1), i(1, -1, 1), i(1, 1, 1), i(-1, 1, 1)],
             [i(-1, -1, -1), i(1, -1, -1), i(1, -1, 1), i(-1, -1, 1)],
             [i(-1, 1, -1), i(-1, 1, 1), i(1, 1, 1), i(1, 1, -1)],
             [i(-1, -1, -1), i(-1, -1, 1), i(-1, 1, 1), i(-1, 1, -1)],
             [i(1, -1, -1), i(1, 1, -1), i(1, 1, 1), i(1, -1, 1)]]
    return mesh_of(faces, 8), pts


def mesh_of(faces, n, edge_sharp=None, vert_sharp=None) -> Mesh:
    """A Mesh of face lists; ``edge_sharp`` maps (a, b) vertex pairs to sharpness."""
    counts = [len(f) for f in faces]
    verts = np.concatenate([np.asarray(f, np.int64) for f in faces])
    hs = np.zeros(verts.size)
    if edge_sharp:
        k = 0
        for f in faces:
            for j in range(len(f)):
                a, b = f[j], f[(j + 1) % len(f)]
                hs[k] = edge_sharp.get((a, b), edge_sharp.get((b, a), 0.0))
                k += 1
    vs = np.zeros(n)
    for v, s in (vert_sharp or {}).items():
        vs[v] = s
    return Mesh(np.array(counts), verts, n, hs, vs)


def uniform_limit(mesh: Mesh, points: np.ndarray, level: int) -> list[np.ndarray]:
    """Limit points on a grid over every patch (patches numbered as
    :func:`usdrad.surface.tree.build` does: faces in order, an n-gon's corners in turn):
    a list of (N + 1, N + 1, 3) arrays indexed [i (u), j (v)], N = 2**level for a quad's
    patch and 2**(level - 1) for an n-gon's (its patches start one step down)."""
    n = 2 ** level
    patches = []
    for f in range(mesh.n_faces):
        patches += [(f, -1)] if mesh.counts[f] == 4 else [(f, k) for k in range(mesh.counts[f])]
    # faces of the current level: (patch, lower-left iu, iv, size, rot)
    pos = {(f, c): i for i, (f, c) in enumerate(patches)}
    cur = mesh
    vals = np.asarray(points, float)
    info = []
    for f in range(mesh.n_faces):
        if mesh.counts[f] == 4:
            info.append((pos[(f, -1)], 0, 0, n, 0, True))
        else:
            info.append((f, 0, 0, n, 0, False))
    for _ in range(level):
        r = refine(cur, np.arange(cur.n_faces))
        vals = r.matrix @ vals
        new = []
        for c in range(r.child.n_faces):
            p, iu, iv, size, rot, is_patch = info[r.parent[c]]
            slot = r.slot[c]
            if not is_patch:            # an n-gon's children are patches of their own
                new.append((pos[(p, slot)], 0, 0, n // 2, 0, True))
                continue
            q = (slot - rot) % 4
            h = size // 2
            du, dv = ((0, 0), (h, 0), (h, h), (0, h))[q]
            new.append((p, iu + du, iv + dv, h, (4 - q) % 4, True))
        info = new
        cur = r.child
    lim = limit_rows(cur, np.arange(cur.n)) @ vals
    grids = [np.full((n + 1, n + 1, 3) if c < 0 else (n // 2 + 1, n // 2 + 1, 3), np.nan)
             for _, c in patches]
    for c, (p, iu, iv, size, rot, _) in enumerate(info):
        for j, (du, dv) in enumerate(((0, 0), (size, 0), (size, size), (0, size))):
            v = cur.verts[cur.start[c] + (rot + j) % 4]
            grids[p][iu + du, iv + dv] = lim[v]
    return grids


def crease_pyramids_stage(path: str, count: int = 3, sharpness: float = 2.5) -> str:
    """A stand-in for usd-wg's Creases_SpinningPyramids: ``count`` square pyramids (a quad
    base and four triangles), each a catmullClark Mesh whose base edges are creased
    ``sharpness`` (semi-sharp), whose slanted edges are creased ``sharpness / 2`` and whose
    apex is a semi-sharp corner (``sharpness``), side by side on a floor quad under a dome.
    Returns ``path`` (saved)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    floor.CreatePointsAttr([Gf.Vec3f(-4, -4, 0), Gf.Vec3f(4 * count, -4, 0),
                            Gf.Vec3f(4 * count, 4, 0), Gf.Vec3f(-4, 4, 0)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateSubdivisionSchemeAttr("none")
    pts = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), (0, 0, 1.5)]
    for k in range(count):
        m = UsdGeom.Mesh.Define(stage, f"/World/pyramid{k}")
        m.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        m.CreateFaceVertexCountsAttr([4, 3, 3, 3, 3])
        m.CreateFaceVertexIndicesAttr([0, 3, 2, 1, 0, 1, 4, 1, 2, 4, 2, 3, 4, 3, 0, 4])
        m.CreateCreaseIndicesAttr([0, 1, 2, 3, 0, 0, 4, 1, 4, 2, 4, 3, 4])
        m.CreateCreaseLengthsAttr([5, 2, 2, 2, 2])
        m.CreateCreaseSharpnessesAttr([sharpness] + [sharpness / 2] * 4)
        m.CreateCornerIndicesAttr([4])
        m.CreateCornerSharpnessesAttr([sharpness])
        UsdGeom.Xformable(m).AddTranslateOp().Set(Gf.Vec3d(4.0 * k, 0, 0))
        UsdGeom.Xformable(m).AddRotateZOp().Set(15.0 * k)
    UsdLux.DomeLight.Define(stage, "/World/sky")
    stage.GetRootLayer().Save()
    return path
