"""Blender (``bpy``) as a client of usdrad's output: run with the Python that has ``bpy``.

    python blender_client.py REQUEST.json

Runs in its own process and imports neither usdrad nor pxr (Blender carries its own USD;
bpy 5.0 also pins numpy < 2, so it usually lives in its own virtual environment). For each
job of the request it starts from Blender's empty factory scene, runs the import step given
as Python source (the docs' own snippet) in the job's folder, and records what Blender
made of the stage into ``<out>/<name>.npz``:

* per mesh object ``<name>``: world-space vertex positions (``<name>/points``, (n, 3)),
  polygon sizes and loop vertex indices (``/counts``, ``/indices``), the loop triangles
  Blender hands to its renderers (``/tris`` (T, 3) loop indices, ``/tri_face`` (T,)), and
  each imported attribute (``/attr/<attribute>``: (M, 4) colours or (M,) integers);
* the camera's world matrix, vertical field of view and aspect;
* with ``render``, a Cycles picture of the stage as imported (bounces 0, a white world of
  radiance 1, a pixel filter of 0.01 px so that a pixel is the surface at its centre) written to
  ``<out>/<name>.exr``, and for every pixel the object, polygon, loop triangle and
  barycentric coordinates of the surface point its centre ray hits (``pixels/*``).

Everything else (domains, data types, colour attributes, materials and their Principled BSDF
inputs) goes to ``<out>/<name>.json``.
"""

from __future__ import annotations

import json
import os
import re
import sys

import bpy
import numpy as np
from mathutils import Vector

PRINCIPLED = ("Base Color", "Metallic", "Roughness", "IOR", "Alpha", "Specular Tint",
              "Coat Weight", "Transmission Weight", "Emission Color", "Emission Strength")


def _value(v):
    try:
        return [float(x) for x in v]
    except TypeError:
        return float(v)


def _materials() -> dict:
    out = {}
    for mat in bpy.data.materials:
        info = {"nodes": [], "links": [], "principled": {}}
        if mat.node_tree is not None:
            for node in mat.node_tree.nodes:
                info["nodes"].append([node.type, node.name,
                                      getattr(node, "attribute_name", None)])
                if node.type == "BSDF_PRINCIPLED":
                    info["principled"] = {s.name: _value(s.default_value) for s in node.inputs
                                          if s.name in PRINCIPLED}
            info["links"] = [[link.from_node.type, link.from_socket.name, link.to_node.type,
                              link.to_socket.name] for link in mat.node_tree.links]
        out[mat.name] = info
    return out


def _mesh(ob, arrays: dict) -> dict:
    me = ob.data
    me.calc_loop_triangles()
    n = len(me.vertices)
    co = np.empty(n * 3, np.float64)
    me.vertices.foreach_get("co", co)
    m = np.array(ob.matrix_world, np.float64)
    pts = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    counts = np.empty(len(me.polygons), np.int64)
    me.polygons.foreach_get("loop_total", counts)
    idx = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", idx)
    tris = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("loops", tris)
    tri_face = np.empty(len(me.loop_triangles), np.int64)
    me.loop_triangles.foreach_get("polygon_index", tri_face)
    name = ob.name
    arrays.update({f"{name}/points": pts, f"{name}/counts": counts, f"{name}/indices": idx,
                   f"{name}/tris": tris.reshape(-1, 3), f"{name}/tri_face": tri_face})
    attrs = {}
    for a in me.attributes:
        if a.name.startswith(".") or a.name == "position":
            continue
        attrs[a.name] = [a.domain, a.data_type]
        if a.data_type in ("FLOAT_COLOR", "BYTE_COLOR"):
            v = np.empty(len(a.data) * 4, np.float64)
            a.data.foreach_get("color", v)
            arrays[f"{name}/attr/{a.name}"] = v.reshape(-1, 4)
        elif a.data_type in ("INT", "FLOAT"):
            v = np.empty(len(a.data), np.float64)
            a.data.foreach_get("value", v)
            arrays[f"{name}/attr/{a.name}"] = v
    mats = [m.name if m else None for m in me.materials]
    index = np.empty(len(me.polygons), np.int64)
    me.polygons.foreach_get("material_index", index)
    return {"attributes": attrs, "color_attributes": [c.name for c in me.color_attributes],
            "materials": sorted({mats[i] for i in np.unique(index)} if mats else []),
            "parent": ob.parent.name if ob.parent else None}


def _camera(scene):
    cams = [ob for ob in scene.objects if ob.type == "CAMERA"]
    if not cams:
        return None, None
    cam = cams[0]
    scene.camera = cam
    info = {"name": cam.name, "matrix_world": [list(r) for r in cam.matrix_world],
            "angle_y": cam.data.angle_y, "angle_x": cam.data.angle_x,
            "sensor_fit": cam.data.sensor_fit, "lens": cam.data.lens,
            "sensor_width": cam.data.sensor_width, "sensor_height": cam.data.sensor_height}
    return cam, info


def _render(scene, path: str, width: int, height: int) -> None:
    """Cycles, emission only: what each pixel's centre ray sees, with no noise."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.samples = 1
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.max_bounces = 0
    c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = 0
    c.volume_bounces = c.transparent_max_bounces = 0
    c.filter_width = 0.01
    c.seed = 0
    # a white world of radiance 1 lights every surface: the preview material must add
    # nothing to its emission (and pixels that miss the meshes read exactly 1)
    world = scene.world = bpy.data.worlds.new("white")
    if world.node_tree is None:
        world.use_nodes = True
    (bg,) = [n for n in world.node_tree.nodes if n.type == "BACKGROUND"]
    bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.film_transparent = False
    r.use_compositing = False
    r.threads_mode = "FIXED"
    r.threads = 2
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.image_settings.color_mode = "RGB"
    r.filepath = path
    bpy.ops.render.render(write_still=True)


#: Sub-pixel offsets of the rays cast per pixel: the centre first, then four at a quarter
#: pixel, so that a test can keep the pixels whose surface varies little around the centre
#: (Cycles' single sample lands within a few hundredths of a pixel of it).
OFFSETS = ((0.0, 0.0), (0.25, 0.0), (-0.25, 0.0), (0.0, 0.25), (0.0, -0.25))


def _barycentrics(arrays: dict, name: str, face: np.ndarray, x: np.ndarray):
    """Loop triangle (m, 3) and barycentrics (m, 3) of points ``x`` (m, 3) of polygons
    ``face`` (m,) of mesh ``name``: of the polygon's triangles, the one the point is in."""
    tris, tri_face = arrays[f"{name}/tris"], arrays[f"{name}/tri_face"]
    pts, loops = arrays[f"{name}/points"], arrays[f"{name}/indices"]
    order = np.argsort(tri_face, kind="stable")
    lo = np.searchsorted(tri_face[order], face)
    hi = np.searchsorted(tri_face[order], face, side="right")
    ray = np.repeat(np.arange(face.size), hi - lo)
    tri = order[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)])]
    a, b, c = (pts[loops[tris[tri, k]]] for k in range(3))
    e1, e2, v = b - a, c - a, x[ray] - a
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d20, d21 = (v * e1).sum(1), (v * e2).sum(1)
    den = d00 * d11 - d01 * d01
    s = (d11 * d20 - d01 * d21) / den
    t = (d00 * d21 - d01 * d20) / den
    w = np.stack([1 - s - t, s, t], 1)
    best = np.lexsort((-w.min(1), ray))
    first = best[np.concatenate([[True], ray[best][1:] != ray[best][:-1]])]
    return tris[tri[first]], w[first]


def _pixels(scene, cam, width: int, height: int, arrays: dict, meshes: dict) -> None:
    """Surface points under every pixel (pixel row 0 is the top of the picture), for each of
    :data:`OFFSETS`: ``pixels/object`` (P, 5) index into ``pixels/names`` (-1: no mesh),
    ``pixels/face`` (P, 5), ``pixels/loops`` (P, 5, 3), ``pixels/bary`` (P, 5, 3)."""
    deps = bpy.context.evaluated_depsgraph_get()
    frame = [Vector(v) for v in cam.data.view_frame(scene=scene)]   # TR, BR, BL, TL
    top_left, top_right, bottom_left = frame[3], frame[0], frame[2]
    mw = cam.matrix_world
    origin = mw.translation
    names = sorted(meshes)
    k = len(OFFSETS)
    n = width * height
    obj = np.full(n * k, -1, np.int64)
    face = np.full(n * k, -1, np.int64)
    loc = np.zeros((n * k, 3))
    for i in range(n * k):
        (r, c), (dx, dy) = divmod(i // k, width), OFFSETS[i % k]
        p = top_left + (top_right - top_left) * ((c + 0.5 + dx) / width) + \
            (bottom_left - top_left) * ((r + 0.5 + dy) / height)
        hit, x, _, f, ob, _ = scene.ray_cast(deps, origin, (mw @ p - origin).normalized())
        if hit and ob.name in meshes:
            obj[i], face[i], loc[i] = names.index(ob.name), f, x
    loops = np.zeros((n * k, 3), np.int64)
    bary = np.zeros((n * k, 3))
    for j, name in enumerate(names):
        sel = np.flatnonzero(obj == j)
        if sel.size:
            loops[sel], bary[sel] = _barycentrics(arrays, name, face[sel], loc[sel])
    arrays.update({"pixels/object": obj.reshape(n, k), "pixels/face": face.reshape(n, k),
                   "pixels/loops": loops.reshape(n, k, 3), "pixels/bary": bary.reshape(n, k, 3),
                   "pixels/names": np.array(names), "pixels/shape": np.array([height, width])})


def run_job(job: dict, out: str, import_code: str) -> None:
    """One import: ``job`` has ``name``, ``cwd`` (where the snippet runs), optionally
    ``filepath`` (replaces the snippet's ``filepath="..."``) and ``render`` ([w, h])."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if "filepath" in job:
        import_code = re.sub(r'filepath="[^"]*"', f'filepath="{job["filepath"]}"', import_code)
    here = os.getcwd()
    os.chdir(job["cwd"])
    try:
        exec(compile(import_code, "docs/consumers.md", "exec"), {"__name__": "__docs__"})
    finally:
        os.chdir(here)
    scene = bpy.context.scene
    arrays: dict = {}
    meshes = {ob.name: _mesh(ob, arrays) for ob in scene.objects if ob.type == "MESH"}
    cam, cam_info = _camera(scene)
    info = {"meshes": meshes, "camera": cam_info, "materials": _materials(),
            "objects": {ob.name: [ob.type, ob.parent.name if ob.parent else None]
                        for ob in scene.objects},
            "unit_scale": scene.unit_settings.scale_length,
            "blender": bpy.app.version_string}
    if job.get("render") and cam is not None:
        w, h = job["render"]
        _render(scene, os.path.join(out, job["name"] + ".exr"), w, h)
        _pixels(scene, cam, w, h, arrays, meshes)
    np.savez(os.path.join(out, job["name"] + ".npz"), **arrays)
    with open(os.path.join(out, job["name"] + ".json"), "w") as f:
        json.dump(info, f)


def main(request_path: str) -> None:
    with open(request_path) as f:
        req = json.load(f)
    for job in req["jobs"]:
        run_job(job, req["out"], req["import_code"])


if __name__ == "__main__":
    main(sys.argv[1])
