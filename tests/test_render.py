"""usdrad render: frames, tone mapping, exact per-pixel fields, files, image regression.

Every image here is drawn off-screen at a small size. The regression baseline lives in
``tests/baseline/render_cornell_box.npz``; regenerate it (after a deliberate change of the
estimator or of the camera code) with ``pytest tests/test_render.py --generate-ref``.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from support.scenes import one_patch_scene
from support.stages import STAGES, square, write_stage

import usdrad
from usdrad import bakelayer, bases, mesh, render
from usdrad.bakelayer import CameraView
from usdrad.cli import main
from usdrad.color import LUMA

BASELINE = os.path.join(os.path.dirname(__file__), "baseline", "render_cornell_box.npz")


# --------------------------------------------------------------------------- pure numpy

def test_frames_place_t_junction_points_on_their_edges():
    # unit quad with a hanging point on the bottom edge at 1/2 and on the right at 1/4
    pts = np.array([[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1, 0.25, 0], [1, 1, 0], [0, 1, 0.]])
    fr = render.face_frames(pts, np.array([6]), np.arange(6))
    assert fr.n_corners.tolist() == [4]
    assert fr.corners[0].tolist() == [0, 2, 4, 5]
    np.testing.assert_allclose(fr.st, [[0, 0], [0.5, 0], [1, 0], [1, 0.25], [1, 1], [0, 1]],
                               atol=1e-12)


def test_frames_of_a_triangle_and_a_face_starting_mid_edge():
    pts = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [1, 0, 0.]])
    fr = render.face_frames(pts, np.array([3, 4]), np.array([0, 1, 2, 3, 1, 2, 0]))
    assert fr.n_corners.tolist() == [3, 3]
    np.testing.assert_allclose(fr.st[:3], [[0, 0], [1, 0], [0, 1]], atol=1e-12)
    # second face starts at the mid-edge point: corner 0 is then pts[1]
    assert fr.corners[1, :3].tolist() == [1, 2, 3]
    # the mid-edge point lies on the last edge (corner 2 -> corner 0), halfway
    np.testing.assert_allclose(fr.st[3:], [[0, 0.5], [0, 0], [1, 0], [0, 1]], atol=1e-12)


def test_fan_triangulates_every_polygon():
    tris, face = render.fan(np.array([3, 4, 6]))
    assert face.tolist() == [0, 1, 1, 2, 2, 2, 2]
    assert tris[0].tolist() == [0, 1, 2]
    assert tris[1:3].tolist() == [[3, 4, 5], [3, 5, 6]]
    assert tris[-1].tolist() == [7, 11, 12]


def test_srgb_transfer_function_known_values():
    x = np.array([0.0, 0.0031308, 0.18, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(render.srgb_encode(x),
                               [0.0, 0.0404500, 0.4613561, 0.7353570, 1.0, 1.0], atol=1e-6)


def test_tonemap_clip_and_reinhard():
    rad = np.array([[[0.09, 0.09, 0.09], [4.0, 4.0, 4.0]]])
    clip = render.tonemap(rad, 2.0, "clip")
    np.testing.assert_allclose(clip[0, 0], render.srgb_encode(np.array(0.18)), atol=1e-9)
    np.testing.assert_allclose(clip[0, 1], 1.0)
    rh = render.tonemap(rad, 2.0, "reinhard")
    np.testing.assert_allclose(rh[0, 1], render.srgb_encode(np.array(8.0 / 9.0)), atol=1e-9)
    with pytest.raises(usdrad.UsdradError):
        render.tonemap(rad, 1.0, "filmic")


def test_auto_exposure_maps_log_average_to_key():
    rad = np.full((4, 4, 3), 0.05)
    rad[:, 2:] = 5.0                                  # log-average 0.5
    alpha = np.ones((4, 4))
    s = render.auto_exposure(rad, alpha)
    assert abs(s * 0.5 - render.KEY) < 1e-3 * render.KEY
    # no contrast: brightened until the brightest pixel is white, not further
    assert render.auto_exposure(np.full((4, 4, 3), 0.5), alpha) == pytest.approx(2.0)


def test_auto_exposure_ignores_black_surfaces():
    """Black (unlit) pixels do not pull the exposure: a black ground around a grey lit
    patch exposes for the patch, as without the ground."""
    rad = np.zeros((10, 10, 3))
    rad[4:6, 4:6] = 0.05
    rad[4, 4] = 5.0                                   # a lamp
    alpha = np.ones((10, 10))
    patch = rad[4:6, 4:6].copy()
    assert render.auto_exposure(rad, alpha) == pytest.approx(
        render.auto_exposure(patch, np.ones((2, 2))))


def test_edge_mask_marks_face_changes():
    face = np.array([[0, 0, 1], [0, 0, 1], [2, 2, 1]])
    m = render.edge_mask(face)
    assert m[0, 1] and m[1, 1] and m[1, 0] and not m[0, 0]


# --------------------------------------------------------------------------- rasterising

def _top_camera(size=1.0):
    """Looking straight down -z at the unit square from z = 3."""
    return CameraView(np.array([0.5, 0.5, 3.0]), np.array([0, 0, -1.0]),
                      np.array([0, 1.0, 0]), 2 * np.degrees(np.arctan(0.6 * size / 3.0)))


def _pixel_uv(camera, w, h):
    """Where each pixel centre's ray meets z = 0 (for the top camera)."""
    half = np.tan(np.radians(camera.vfov) / 2) * 3.0
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    x = 0.5 + ((j + 0.5) / w * 2 - 1) * half
    y = 0.5 + (1 - (i + 0.5) / h * 2) * half
    return x, y


def test_bilinear_field_is_exact_at_every_pixel():
    scene = one_patch_scene([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    el = mesh.uniform(scene, 1)
    vt = mesh.vertices(scene, el)
    uv = mesh.vertex_points(scene, el, vt).uv[:, 0]

    def f(u, v):
        return 1.0 + 2.0 * u + 3.0 * v + 4.0 * u * v

    vals = np.repeat(f(uv[:, 0], uv[:, 1])[:, None], 3, 1) * np.array([1.0, 0.5, 0.25])
    dm = render.from_field(scene, el, vt, bases.VertexField(vals, 0 * vals))
    cam = _top_camera()
    img = render.render_mesh(dm, cam, 64, 64)
    x, y = _pixel_uv(cam, 64, 64)
    inside = (x > 0.02) & (x < 0.98) & (y > 0.02) & (y < 0.98)
    assert img.alpha[inside].min() == 1.0
    assert img.alpha[(x < -0.02) | (x > 1.02)].max() == 0.0
    want = f(x, y) / np.pi
    got = img.radiance[..., 0]
    # exact barycentrics from the pixel's ray: float32 radiance rounding only
    assert np.abs(got - want)[inside].max() < 1e-6 * np.abs(want).max()
    np.testing.assert_allclose(img.radiance[..., 2][inside], 0.25 * got[inside], rtol=1e-5)


def test_uniform_field_is_one_value_per_face_and_edges_follow_faces():
    scene = one_patch_scene([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    el = mesh.uniform(scene, 1)
    vt = mesh.vertices(scene, el)
    vals = np.repeat(np.arange(1.0, 5.0)[:, None], 3, 1)
    dm = render.from_field(scene, el, vt, bases.ElementField(vals, 0 * vals))
    img = render.render_mesh(dm, _top_camera(), 48, 48)
    cov = img.alpha > 0
    got = img.radiance[..., 1][cov] * np.pi
    np.testing.assert_allclose(got, vals[img.face[cov], 1], rtol=1e-6)
    assert set(np.unique(img.face[cov])) == {0, 1, 2, 3}


def _two_quad_stage(tmp_path):
    return write_stage(tmp_path / "two.usda", [
        dict(name="floor", faces=[square(0, 0, 0, 2, "y")], albedo=(0.6, 0.5, 0.4)),
        dict(name="lamp", faces=[square(0, 1, 0, 1, "y", flip=True)], albedo=(0.2, 0.2, 0.2),
             emission=(2.0, 2.0, 2.0)),
    ])


@pytest.mark.parametrize("basis", ["constant", "bilinear", "legendre:2"])
def test_layer_and_memory_paths_draw_the_same_picture(tmp_path, basis):
    """The layer path (primvars, faces' geometric frames; ``radiosity:coeffs`` for Legendre)
    and the in-memory path (the field's own ``evaluate``) agree pixel for pixel."""
    stage = _two_quad_stage(tmp_path)
    out = str(tmp_path / "b.usda")
    res = usdrad.bake(stage, out, basis=basis, level=2, samples=8, progress=False,
                      validate=False)
    layer = bakelayer.read_bake(out)
    assert layer.settings["basis"] == basis
    cam = bakelayer.auto_camera(*res.scene.bounds, "Y")
    a = render.render_mesh(render.from_layer(layer), cam, 64, 64)
    b = render.render_mesh(render.from_field(res.scene, res.elements, res.vertices, res.field),
                           cam, 64, 64)
    assert a.alpha.sum() > 500
    assert np.array_equal(a.alpha, b.alpha)
    scale = float(np.abs(b.radiance).max())
    assert np.abs(a.radiance - b.radiance).max() < 1e-5 * scale + 1e-6   # float32 layer


def test_camera_of_the_cornell_box_is_the_classic_one():
    cam = bakelayer.read_camera(f"{STAGES}/cornell_box.usda")
    assert cam.path == "/World/Camera"
    np.testing.assert_allclose(cam.position, [278, 273, -800], atol=1e-9)
    np.testing.assert_allclose(cam.direction, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(cam.up, [0, 1, 0], atol=1e-9)
    assert abs(cam.vfov - 39.3) < 0.05
    with pytest.raises(usdrad.UsdradError, match="no UsdGeom.Camera at /World/Geom"):
        bakelayer.read_camera(f"{STAGES}/cornell_box.usda", "/World/Geom")



def test_a_stage_without_a_camera_gets_none(tmp_path):
    assert bakelayer.read_camera(_two_quad_stage(tmp_path)) is None


def test_clipping_is_widened_to_the_geometry():
    cam = CameraView(np.zeros(3), np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), 90.0,
                     clipping=(1.0, 1e5))
    got = render.fit_clipping(cam, np.array([[0, 0, 0.5], [0, 0, 2.0]]))
    assert got.clipping[0] <= 2e-3 and got.clipping[1] == 1e5


def test_auto_camera_sees_the_whole_box():
    cam = bakelayer.auto_camera(np.zeros(3), np.ones(3), "Y")
    to_centre = 0.5 - cam.position
    assert np.dot(to_centre / np.linalg.norm(to_centre), cam.direction) > 0.9999
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T
    d = corners - cam.position
    ang = np.degrees(np.arccos(d @ cam.direction / np.linalg.norm(d, axis=1)))
    assert ang.max() < cam.vfov / 2


# --------------------------------------------------------------------------- files

@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    """Two small Cornell-box bakes: constant level 1 (coarse) and level 2 (fine)."""
    d = tmp_path_factory.mktemp("cornell")
    src = shutil.copy(f"{STAGES}/cornell_box.usda", d / "cornell_box.usda")
    coarse = str(d / "coarse.usda")
    fine = str(d / "fine.usda")
    usdrad.bake(str(src), coarse, level=1, samples=16, seed=0, progress=False, validate=False)
    res = usdrad.bake(str(src), fine, level=2, samples=32, seed=0, progress=False,
                      validate=False)
    return str(src), coarse, fine, res


def test_cornell_box_is_recognisable_from_the_classic_camera(tmp_path, cornell):
    src, _, fine, _ = cornell
    png = str(tmp_path / "c.png")
    pic = render.render_files(src, [fine], png, width=96)
    rad = pic.images[0].radiance
    h, w, _ = rad.shape
    mid = slice(h // 3, 2 * h // 3)
    left, right = rad[mid, 2:w // 8], rad[mid, -w // 8:-2]
    assert np.mean(left[..., 0]) > 3 * np.mean(left[..., 1])      # red wall on the left
    assert np.mean(right[..., 1]) > 2 * np.mean(right[..., 0])    # green wall on the right
    top = rad[: h // 4, 3 * w // 8: 5 * w // 8] @ LUMA
    assert top.max() > 10 * np.median(rad[pic.images[0].alpha > 0] @ LUMA)   # the lamp
    png_pix, meta, chans = render.read_image(png)
    assert png_pix.shape == (96, 96, 3)
    exr, emeta, echans = render.read_image(pic.exr)
    assert echans == ["R", "G", "B", "A"]
    np.testing.assert_allclose(exr[..., :3], rad, rtol=1e-6)
    bake = json.loads(emeta["usdrad:bake"])
    assert bake["level"] == 2 and bake["samples"] == 32 and bake["basis"] == "constant"
    assert emeta["usdrad:camera"] == "/World/Camera"
    assert emeta["usdrad:tonemap"] == "clip"
    assert json.loads(meta["usdrad:bake"]) == bake


def test_image_regression_against_baseline(cornell, generate_ref):
    """The fine bake from the classic camera at 64 x 64, against a stored render: coverage
    must match and covered pixels agree within 5 combined standard errors."""
    src, _, fine, res = cornell
    cam = bakelayer.read_camera(src)
    img = render.render_mesh(render.from_layer(bakelayer.read_bake(fine)), cam, 64, 64)
    se_field = bases.nodal_field(res.field.stderr, res.field.stderr, res.field.interpolation)
    se = render.render_mesh(render.from_field(res.scene, res.elements, res.vertices, se_field),
                            cam, 64, 64).radiance
    if generate_ref:
        np.savez_compressed(BASELINE, radiance=img.radiance, stderr=se, alpha=img.alpha)
        pytest.skip("render baseline regenerated")
    assert os.path.exists(BASELINE), "no baseline: pytest tests/test_render.py --generate-ref"
    base = np.load(BASELINE)
    same = img.alpha == base["alpha"]
    assert same.mean() > 0.995
    both = (img.alpha > 0) & (base["alpha"] > 0)
    tol = 5 * np.sqrt(se**2 + base["stderr"] ** 2) + 1e-6
    ok = np.abs(img.radiance - base["radiance"]) <= tol
    assert ok[both].mean() > 0.99          # silhouette pixels may pick the other face


def test_comparison_from_two_bakes(tmp_path, cornell):
    src, coarse, fine, _ = cornell
    png = str(tmp_path / "cmp.png")
    pic = render.render_files(src, [fine, coarse], png, width=64, edges=True)
    assert len(pic.images) == 2
    pix, meta, chans = render.read_image(pic.exr)
    assert sorted(chans) == sorted(["coarse.R", "coarse.G", "coarse.B", "R", "G", "B",
                                    "difference.Y", "A"])

    def ch(*names):
        return np.stack([pix[..., chans.index(n)] for n in names], -1)

    diff = np.abs((ch("R", "G", "B") - ch("coarse.R", "coarse.G", "coarse.B"))
                  @ LUMA.astype(np.float32))
    both = (ch("A")[..., 0] > 0) & (pic.images[0].alpha > 0)
    np.testing.assert_allclose(ch("difference.Y")[..., 0][both], diff[both], rtol=1e-4,
                               atol=1e-6)
    np.testing.assert_allclose(ch("R", "G", "B"), pic.images[1].radiance, rtol=1e-6)
    # coarse is the one with fewer elements whatever the order given
    assert json.loads(meta["usdrad:coarseBake"])["level"] == 1
    assert json.loads(meta["usdrad:bake"])["level"] == 2
    # a coarser mesh loses the light's falloff: the two differ, and by less than the signal
    rel = float(meta["usdrad:meanRelativeDifference"])
    assert 0.01 < rel < 0.5
    img, _, _ = render.read_image(png)
    assert img.shape[1] > 3 * 64 and img.shape[0] > 64


def test_comparison_of_one_bake_at_two_levels(tmp_path, cornell):
    src, _, fine, res = cornell
    png = str(tmp_path / "one.png")
    pic = render.render_files(src, [fine], png, width=48, compare=True, coarse_level=0,
                              exr=False)
    assert pic.exr is None and os.path.exists(png)
    # the coarse side is the element average of the fine one: area-weighted means agree
    layer = bakelayer.read_bake(fine)
    dm = render.coarsened(layer, 0)
    assert dm.settings["level"] == 0 and dm.settings["projectedFrom"] == 2
    area = mesh.areas(res.scene, res.elements)
    fine_mean = (area[:, None] * res.field.values).sum(0) / area.sum()
    el0 = mesh.uniform(res.scene, 0)
    a0 = mesh.areas(res.scene, el0)
    vals0 = dm.evaluate(np.arange(len(el0)), np.full((len(el0), 2), 0.5), None, None)
    np.testing.assert_allclose((a0[:, None] * vals0).sum(0) / a0.sum(), fine_mean,
                               rtol=1e-6)   # float32 layer values


def test_cli_render_writes_png_and_exr(tmp_path, cornell, capsys):
    src, coarse, _, _ = cornell
    out = str(tmp_path / "cli.png")
    assert main(["render", src, coarse, "-o", out, "--width", "32", "--tonemap", "reinhard",
                 "--exposure", "1"]) == 0
    assert os.path.exists(out) and os.path.exists(out[:-4] + ".exr")
    assert "wrote" in capsys.readouterr().err


@pytest.mark.parametrize("argv,msg", [
    (["--camera", "/World/Nope"], "no UsdGeom.Camera"),
    (["-o", "x.jpg"], "must end in .png"),
    (["--width", "2"], "--width"),
])
def test_cli_render_user_errors(tmp_path, cornell, capsys, argv, msg):
    src, coarse, _, _ = cornell
    argv = [a if a != "x.jpg" else str(tmp_path / "x.jpg") for a in argv]
    assert main(["render", src, coarse, *argv]) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_render_without_a_bake_says_what_to_do(tmp_path, capsys):
    src = shutil.copy(f"{STAGES}/furnace.usda", tmp_path / "furnace.usda")
    assert main(["render", str(src)]) == 2
    assert "run usdrad bake first" in capsys.readouterr().err


def test_furnace_renders_b_equals_4_everywhere(tmp_path):
    src = shutil.copy(f"{STAGES}/furnace.usda", tmp_path / "furnace.usda")
    out = str(tmp_path / "f.usda")
    res = usdrad.bake(str(src), out, level=1, samples=64, progress=False, validate=False)
    pic = render.render_files(str(src), [out], str(tmp_path / "f.png"), width=32)
    cov = pic.images[0].alpha > 0
    b = pic.images[0].radiance[cov] * np.pi
    se = float(res.field.stderr.max())
    assert cov.mean() > 0.2
    assert np.abs(b - 4.0).max() < 5 * se + 1e-5


# --------------------------------------------------------------------------- what was baked

CARD_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]     # square(..., "z"): s grows with x, t with y


def _card_stage(tmp_path, cutout=False, wall=False, double_sided=False, dome=0.0):
    """A textured unit card in the z = 0 plane facing +z (albedo: 0.3 left of x = 0, 0.7
    right of it), under a lamp in front of it (z > 0); ``cutout``: its left half is cut out
    (opacity 0 < threshold 0.5); ``wall``: a grey wall behind it (z = -1) over y > 0."""
    from pxr import UsdGeom, UsdLux
    from support.stages import write_image

    alb = np.full((4, 8, 3), 0.3)
    alb[:, 4:] = 0.7
    write_image(tmp_path / "alb.png", alb)
    op = np.zeros((4, 8, 1))
    op[:, 4:] = 1.0
    write_image(tmp_path / "op.png", op)
    tex = {"diffuseColor": {"file": "alb.png", "sourceColorSpace": "raw"}}
    card = {"name": "card", "faces": [square(0, 0, 0, 1, "z")], "albedo": (0.5, 0.5, 0.5),
            "st": CARD_ST, "textures": tex}
    if cutout:
        tex["opacity"] = {"file": "op.png", "sourceColorSpace": "raw"}
        card["opacityThreshold"] = 0.5
    meshes = [card, {"name": "lamp", "faces": [square(0, 1.5, 1.0, 0.6, "y", flip=True)],
                     "albedo": (0, 0, 0), "emission": (8, 8, 8)}]
    if wall:
        meshes.append({"name": "wall", "albedo": (0.5, 0.5, 0.5),
                       "faces": [[(-1.5, 0, -1), (1.5, 0, -1), (1.5, 1.5, -1), (-1.5, 1.5, -1)]]})
    lights = [lambda s: UsdLux.DomeLight.Define(s, "/World/Sky").CreateIntensityAttr(dome)] \
        if dome else []
    src = write_stage(tmp_path / "card.usda", meshes, lights=lights)
    if double_sided:
        from pxr import Usd

        stage = Usd.Stage.Open(src)
        UsdGeom.Mesh(stage.GetPrimAtPath("/World/card")).CreateDoubleSidedAttr(True)
        stage.GetRootLayer().Save()
    return src


def _look(z, fov=26.0):
    """A camera on the z axis at ``z`` looking at the origin."""
    return CameraView(np.array([0, 0, float(z)]), np.array([0, 0, -np.sign(z)], float),
                      np.array([0, 1.0, 0]), fov)


def test_cut_out_texels_are_drawn_transparent(tmp_path):
    """The card's cut-out half shows the wall behind it (top) or the background (bottom);
    its opaque half is the card."""
    src = _card_stage(tmp_path, cutout=True, wall=True)
    out = tmp_path / "card.radiosity.usda"
    usdrad.bake(src, str(out), level=3, samples=16, seed=2, progress=False)
    dm = render.textured_from_layer(bakelayer.read_bake(str(out)))
    assert dm is not None and dm.cutout is not None
    img = render.render_mesh(dm, _look(3.0), 64, 64)
    y = img.radiance @ LUMA
    # pixel columns/rows of the card's quarters (the card spans about 26..38 at 64 px)
    left, right, top, bottom = slice(24, 29), slice(35, 40), slice(25, 29), slice(35, 39)
    assert np.all(img.alpha[bottom, left] == 0)           # cut out, nothing behind
    assert np.all(img.alpha[top, left] == 1)              # cut out, the wall behind
    assert np.all(img.alpha[:, right][top] == 1) and np.all(img.alpha[bottom, right] == 1)
    # the wall is further away and grey: not the card's bright right half
    assert y[top, left].mean() < 0.8 * y[top, right].mean()
    # the card's own faces are where it is opaque, never where it is cut out
    card_faces = dm.cut_faces
    assert card_faces[img.face[bottom, right]].all()
    assert not card_faces[img.face[top, left]].any()
    png = os.environ.get("USDRAD_TEST_PNG_DIR", str(tmp_path))
    render.picture(dm, _look(3.0), png + "/cut_front.png", width=96)
    assert main(["render", src, str(out), "-o", png + "/cut.png", "--width", "96",
                 "--no-exr"]) == 0


def test_back_of_a_textured_double_sided_card_is_drawn_from_its_back_values(tmp_path):
    """Lamp in front, a dim dome: the back (lit by the dome only) is drawn from
    primvars:irradiance:back, not from the front's irradiance."""
    from pxr import Sdf

    src = _card_stage(tmp_path, double_sided=True, dome=0.05)
    out = tmp_path / "card.radiosity.usda"
    usdrad.bake(src, str(out), level=2, samples=64, seed=4, progress=False)
    layer = Sdf.Layer.FindOrOpen(str(out))
    spec = layer.GetPrimAtPath("/World/card")
    for name in ("primvars:irradiance:back", "primvars:irradiance:back:stderr",
                 "primvars:radiosity:back"):
        assert spec.attributes.get(name) is not None, name
    irr_b = np.asarray(spec.attributes["primvars:irradiance:back"].default, float)
    irr_f = np.asarray(spec.attributes["primvars:irradiance"].default, float)
    assert (irr_f @ LUMA).mean() > 3 * (irr_b @ LUMA).mean()   # the lamp lights the front
    dm = render.textured_from_layer(bakelayer.read_bake(str(out)))
    back = render.render_mesh(dm, _look(-3.0), 64, 64)
    m = back.face >= 0
    x = np.linspace(-1, 1, 64)[None, :].repeat(64, 0)     # pixel column: behind, x flips
    yb = back.radiance @ LUMA
    # exact per pixel: rho(texel) * irradiance:back, both halves (rho 0.3 | 0.7)
    left_px, right_px = m & (x > 0.1), m & (x < -0.1)      # seen from behind, +x is on the left
    ratio = yb[right_px].mean() / yb[left_px].mean()
    assert 0.7 / 0.3 * 0.8 < ratio < 0.7 / 0.3 * 1.25
    want = (0.5 * (0.3 + 0.7)) * (irr_b @ LUMA).mean() / np.pi
    assert abs(yb[m].mean() - want) < 0.15 * want
    front = render.render_mesh(dm, _look(3.0), 64, 64)
    assert (front.radiance @ LUMA)[front.face >= 0].mean() > 3 * yb[m].mean()
    png = os.environ.get("USDRAD_TEST_PNG_DIR", str(tmp_path))
    render.picture(dm, _look(-3.0), png + "/back.png", width=96)
    render.picture(dm, _look(3.0), png + "/front.png", width=96)


def _cube(cx, cy, cz, s):
    h = s / 2
    return [square(cx, cy + h, cz, s, "y"), square(cx, cy - h, cz, s, "y", flip=True),
            square(cx, cy, cz + h, s, "z"), square(cx, cy, cz - h, s, "z", flip=True),
            square(cx + h, cy, cz, s, "x"), square(cx - h, cy, cz, s, "x", flip=True)]


@pytest.mark.parametrize("post", [False, True])
def test_black_ground_and_bright_lamps_are_not_blown_out(tmp_path, post):
    """A black ground under two bright lamp cubes (the issue's scene: exposure x76 before,
    every lamp pixel clipped); with a grey post between them, the post is exposed for."""
    meshes = [{"name": "ground", "faces": [square(0, 0, 0, 6, "y")], "albedo": (0, 0, 0)},
              {"name": "lampA", "faces": _cube(-1, 0.8, 0, 0.3), "albedo": (0, 0, 0),
               "emission": (20, 20, 20)},
              {"name": "lampB", "faces": _cube(1, 0.8, 0, 0.3), "albedo": (0, 0, 0),
               "emission": (20, 20, 20)}]
    if post:
        meshes.append({"name": "post", "faces": _cube(0, 0.4, 0, 0.8),
                       "albedo": (0.5, 0.5, 0.5)})
    src = write_stage(tmp_path / "dark.usda", meshes)
    out = tmp_path / "dark.radiosity.usda"
    usdrad.bake(src, str(out), level=2, samples=16, seed=1, progress=False)
    png = os.environ.get("USDRAD_TEST_PNG_DIR", str(tmp_path)) + f"/dark{int(post)}.png"
    pic = render.render_files(src, [str(out)], png, width=96)
    img = pic.images[0]
    y = img.radiance @ LUMA
    lamp = y > 10.0                                  # the lamps' radiance is 20
    assert lamp.sum() > 4
    if not post:
        # the lamps are what is lit: white, not blown out far past it
        assert pic.scale == pytest.approx(1 / y[lamp].max(), rel=1e-6)
        assert pic.scale * y[lamp].min() > 0.5
    else:
        lit = (img.alpha > 0) & ~lamp & (y > 0)
        assert lit.sum() > 50
        assert np.median(pic.scale * y[lit]) < 1.0     # the post is drawn, not clipped
        assert pic.scale < 20
