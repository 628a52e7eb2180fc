"""Textured materials: lookups against OpenImageIO's TextureSystem, exact bakes (Lambert's
formula times a texture, an emission texture, a cut-out card's shadow), a texture inside a
.usdz, the compiled paths against the numpy reference on a textured scene, and bad input.

Monte Carlo checks are z-tests: every element's estimate lies within 4.5 of its own
standard errors of the exact answer (computed by quadrature of the same texture function:
bilinear between texel centres of the sRGB-decoded texels).
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import OpenImageIO as oiio
import pytest
from support.analytic import lambert_irradiance
from support.stages import square, write_image, write_stage

import usdrad
from usdrad import mesh
from usdrad.mesh.geometry import element_uv, quadrature
from usdrad.methods import pathtrace
from usdrad.texture import BLACK, CHANNELS, CLAMP, MIRROR, REPEAT, build_table, default_binding_row
from usdrad.trace import Engine, element_streams
from usdrad.trace.paths import trace_paths_compiled, trace_paths_numpy
from usdrad.usd.images import Image, linearize, srgb_decode
from usdrad.usd.read import read_stage

Z = 4.5


def _bilinear_ref(img, s, t, wrap="clamp"):
    """Independent bilinear lookup (texel centres, st (0, 0) lower-left) of img (H, W, C)."""
    h, w = img.shape[:2]
    x = s * w - 0.5
    y = (1 - t) * h - 0.5
    i0, j0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - i0, y - j0
    out = 0
    for dj, wy in ((0, 1 - fy), (1, fy)):
        for di, wx in ((0, 1 - fx), (1, fx)):
            i, j = i0 + di, j0 + dj
            if wrap == "clamp":
                i, j = np.clip(i, 0, w - 1), np.clip(j, 0, h - 1)
            out = out + (wx * wy)[:, None] * img[j, i]
    return out


# ------------------------------------------------------------------ lookups vs TextureSystem

@pytest.mark.parametrize("wrap,ts_wrap", [("black", oiio.Wrap.Black), ("clamp", oiio.Wrap.Clamp),
                                          ("repeat", oiio.Wrap.Periodic),
                                          ("mirror", oiio.Wrap.Mirror)])
def test_lookups_agree_with_openimageio_texture_system(tmp_path, wrap, ts_wrap):
    """Bilinear lookups at 300 points (inside and outside [0, 1]^2) equal TextureSystem's
    ``texture()`` (bilinear, one MIP level, zero derivatives, t flipped: OIIO's t runs
    down) to 2e-6 (float32 texels and OIIO's float arithmetic)."""
    rng = np.random.default_rng(7)
    img = rng.random((7, 13, 3)).astype(np.float32)
    path = write_image(tmp_path / "noise.exr", img, bits=32)
    ts = oiio.TextureSystem()
    opt = oiio.TextureOpt()
    opt.interpmode = oiio.InterpMode.Bilinear
    opt.mipmode = oiio.MipMode.OneLevel
    opt.swrap = opt.twrap = ts_wrap
    bi, bf = default_binding_row()
    bi[1] = bi[2] = {"black": BLACK, "clamp": CLAMP, "repeat": REPEAT, "mirror": MIRROR}[wrap]
    bi[0] = 0
    rgba = np.concatenate([img, np.ones((7, 13, 1), np.float32)], -1)
    table = build_table([rgba], [path], bi[None], bf[None], np.zeros((0, 2), np.int64), ["t"])
    st = rng.uniform(-1.5, 2.5, (300, 2))
    ours = table.lookup(np.zeros(300, np.int64), st)
    theirs = np.array([ts.texture(path, opt, float(s), float(1 - t), 0, 0, 0, 0, 3)
                       for s, t in st])
    np.testing.assert_allclose(ours, theirs, atol=2e-6)


def test_srgb_decoding_is_the_iec_curve_and_mip_levels_average():
    x = np.linspace(0, 1, 256)
    lin = srgb_decode(x)
    enc = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(enc, x, atol=1e-12)
    img = np.arange(5 * 6 * 4, dtype=np.float32).reshape(5, 6, 4)
    bi, bf = default_binding_row()
    table = build_table([img], ["x"], bi[None], bf[None], np.zeros((0, 2), np.int64), ["t"])
    sizes = [tuple(table.levels[k, 1:]) for k in range(table.images[0, 1])]
    assert sizes == [(6, 5), (3, 3), (2, 2), (1, 1)]
    lv1 = table.image_level(0, 1)
    padded = np.concatenate([img, img[-1:]], 0)
    # no binding reads alpha: the table keeps RGB
    assert lv1.shape == (3, 3, 3)
    np.testing.assert_allclose(lv1, padded.reshape(3, 2, 3, 2, 4).mean(axis=(1, 3))[..., :3],
                               rtol=1e-6)


def test_alpha_is_kept_only_when_a_binding_reads_it():
    """A table whose bindings read rgb only stores RGB texels and looks up the same values,
    bit for bit, as one that also keeps alpha for an alpha binding; that binding reads it."""
    rng = np.random.default_rng(3)
    img = rng.random((9, 11, 4)).astype(np.float32)
    rgb, _ = default_binding_row()
    rgb[0] = 0
    _, bf = default_binding_row()
    alpha = rgb.copy()
    alpha[3] = CHANNELS["a"]
    no_udim = np.zeros((0, 2), np.int64)
    t3 = build_table([img.copy()], ["x"], rgb[None], bf[None], no_udim, ["t"])
    t4 = build_table([img.copy()], ["x"], np.stack([rgb, alpha]), np.stack([bf, bf]), no_udim,
                     ["t", "a"])
    assert t3.texels.shape[1] == 3 and t4.texels.shape[1] == 4
    assert t3.texels.nbytes == 3 * t4.texels.nbytes // 4
    st = rng.uniform(-0.2, 1.2, (400, 2))
    for level in (0, 1, 2):
        np.testing.assert_array_equal(t3.lookup(np.zeros(400, np.int64), st, level),
                                      t4.lookup(np.zeros(400, np.int64), st, level))
    a = t4.lookup(np.ones(400, np.int64), st)
    ref = t4.lookup(np.zeros(400, np.int64), st)
    assert np.all(a[:, 0] == a[:, 1]) and not np.allclose(a, ref)
    inside = np.all((st > 0.1) & (st < 0.9), axis=1)
    assert np.all((a[inside] >= img[..., 3].min() - 1e-6) & (a[inside] <= img[..., 3].max()))


@pytest.mark.parametrize("scale", [np.float32(1 / 255), None])
def test_8bit_srgb_table_gives_the_curve_texel_by_texel(scale):
    """The 8-bit decode table equals the power curve bit for bit, whichever rounding the
    reader used for k/255; texels that are not 256 levels (None: noise added) take the
    curve itself."""
    rng = np.random.default_rng(5)
    k = rng.integers(0, 256, (64, 48, 4)).astype(np.float32)
    px = k * scale if scale is not None else rng.random((64, 48, 4), np.float32)
    img = Image(px, None, 4, True, "")
    out, decoded = linearize(img, "auto")
    assert decoded
    assert np.array_equal(out[..., :3], srgb_decode(px[..., :3]).astype(np.float32))
    assert np.array_equal(out[..., 3], px[..., 3])


# ------------------------------------------------------------------ exact bakes

LAMP = [(-0.25, 1.0, 0.25), (0.25, 1.0, 0.25), (0.25, 1.0, -0.25), (-0.25, 1.0, -0.25)][::-1]
FLOOR_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]   # square(): (-x,+z), (+x,+z), (+x,-z), (-x,-z)


def _gradient_png(path, size=(8, 16)):
    """8-bit sRGB PNG whose decoded red grows with s and green with t (blue constant)."""
    h, w = size
    s = (np.arange(w) + 0.5) / w
    t = 1 - (np.arange(h) + 0.5) / h
    enc = np.zeros((h, w, 3))
    enc[..., 0] = 0.15 + 0.8 * s[None, :]
    enc[..., 1] = 0.15 + 0.8 * t[:, None]
    enc[..., 2] = 0.5
    write_image(path, enc)
    # the 8-bit codes write_image stores (it rounds float32 values)
    return srgb_decode(np.round(np.clip(enc.astype(np.float32), 0, 1) * np.float32(255)) / 255)


def _floor_points(scene, el, order=8):
    """Gauss points (E, q, 3), weights (E, q) and patch (u, v) of floor elements."""
    qp, qw, _, _ = quadrature(order)
    st = np.broadcast_to(qp, (len(el), qp.shape[0], 2))
    uv = element_uv(el, st)
    pts = mesh.evaluate(scene, el, st)
    return pts.x, qw, uv


@pytest.mark.parametrize("method", ["pathtrace", "gather", "galerkin"])
def test_textured_floor_is_lambert_times_the_texture(tmp_path, method):
    """Floor albedo from a texture (gradients in s and t, sRGB, clamp) under an emissive
    quad: each element's B is the element average of rho(x) E(x), E by Lambert's formula,
    and its irradiance primvar (pathtrace, gather) the average of E(x)."""
    tex = _gradient_png(tmp_path / "grad.png")
    L = 2.0
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5),
                   st=FLOOR_ST, textures={"diffuseColor": dict(
                       file="grad.png", wrapS="clamp", wrapT="clamp", sourceColorSpace="sRGB")}),
              dict(name="lamp", faces=[LAMP], albedo=(0, 0, 0), emission=(L, L, L))]
    path = write_stage(tmp_path / "floor.usda", meshes)
    res = usdrad.bake(path, str(tmp_path / "out.usda"), level=2, samples=256, seed=1,
                      progress=False, method=method)
    scene, el = res.scene, res.elements
    floor = np.flatnonzero(scene.prim[el.patch] == 0)
    x, qw, uv = _floor_points(scene, el.take(floor))
    e = lambert_irradiance(x.reshape(-1, 3), np.tile([0, 1.0, 0], (x[..., 0].size, 1)),
                           np.array(LAMP[::-1]), L).reshape(x.shape[:2])
    s_t = uv   # the floor's st equals its (u, v) (FLOOR_ST follows the corner order)
    rho = _bilinear_ref(tex, s_t[..., 0].ravel(), s_t[..., 1].ravel()).reshape(*x.shape[:2], 3)
    want_b = np.einsum("eq,eqc,q->ec", e, rho, qw) / qw.sum()
    want_e = (e * qw).sum(1) / qw.sum()
    b, se = res.field.values[floor], res.field.stderr[floor]
    assert np.all(np.abs(b - want_b) < Z * se + 1e-9), np.abs(b - want_b) / se
    # the texture shows: red and green vary across the floor by more than the noise
    assert np.ptp(b[:, 0] / b[:, 2]) > 0.5 and np.ptp(b[:, 1] / b[:, 2]) > 0.5
    if method == "galerkin":
        assert "irradiance" not in res.field.extra
        return
    g, gse = res.field.extra["irradiance"][0][floor], res.field.extra["irradiance:stderr"][0][floor]
    assert np.all(np.abs(g - want_e[:, None]) < Z * gse + 1e-9)
    # and the layer carries irradiance (colour, same interpolation) beside radiosity
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "out.usda"))
    attr = layer.GetPrimAtPath("/World/floor").attributes["primvars:irradiance"]
    assert str(attr.typeName) == "color3f[]" and attr.GetInfo("interpolation") == "uniform"
    assert "primvars:irradiance" not in layer.GetPrimAtPath("/World/lamp").attributes


def test_emission_texture_emits_per_point_and_lights_by_its_power(tmp_path):
    """An emissive quad whose emissiveColor is a texture (raw EXR, 4 x 4 texels, black wrap
    never reached): its own elements average pi * L(x), and a floor below receives
    rho * int L(y) cos cos / r^2 dA (quadrature over the emitter)."""
    rng = np.random.default_rng(3)
    rad = rng.uniform(0.2, 3.0, (4, 4, 3)).astype(np.float32)
    write_image(tmp_path / "glow.exr", rad, bits=32)
    lamp = [(-0.5, 1.0, -0.5), (0.5, 1.0, -0.5), (0.5, 1.0, 0.5), (-0.5, 1.0, 0.5)]   # faces -y
    lamp_st = [(0, 1), (1, 1), (1, 0), (0, 0)]
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5)),
              dict(name="lamp", faces=[lamp], albedo=(0, 0, 0), emission=(9, 9, 9), st=lamp_st,
                   textures={"emissiveColor": dict(file="glow.exr", sourceColorSpace="raw",
                                                   wrapS="clamp", wrapT="clamp")})]
    path = write_stage(tmp_path / "glow.usda", meshes)
    res = usdrad.bake(path, write=False, level=1, samples=256, seed=2, progress=False)
    scene, el, f = res.scene, res.elements, res.field
    assert np.allclose(scene.texture[scene.prim == 1, 1], 0)   # the authored 9 is not used
    lamp_rows = np.flatnonzero(scene.prim[el.patch] == 1)
    x, qw, uv = _floor_points(scene, el.take(lamp_rows), order=16)
    st = np.stack([uv[..., 0], 1 - uv[..., 1]], -1)   # lamp_st: s = u, t = 1 - v
    lrad = _bilinear_ref(rad, st[..., 0].ravel(), st[..., 1].ravel()).reshape(*x.shape[:2], 3)
    want = np.pi * np.einsum("eqc,q->ec", lrad, qw) / qw.sum()
    got, se = f.values[lamp_rows], f.stderr[lamp_rows]
    assert np.all(np.abs(got - want) < Z * se + 1e-6 * want)
    # the floor: quadrature over the emitter (64 x 64 midpoints) at each floor Gauss point
    floor_rows = np.flatnonzero(scene.prim[el.patch] == 0)
    fx, fqw, _ = _floor_points(scene, el.take(floor_rows), order=6)
    g = (np.arange(64) + 0.5) / 64
    su, sv = np.meshgrid(g, g, indexing="ij")
    y = np.stack([su.ravel() - 0.5, np.ones(su.size), 0.5 - sv.ravel()], -1)
    ly = _bilinear_ref(rad, su.ravel(), sv.ravel())
    d = y[None] - fx.reshape(-1, 1, 3)
    r2 = (d**2).sum(-1)
    cos2 = d[..., 1] ** 2 / r2      # both normals along y
    irr = np.einsum("pk,kc->pc", cos2 / r2, ly) / y.shape[0]    # area 1
    want_f = 0.5 * np.einsum("eqc,q->ec", irr.reshape(*fx.shape[:2], 3), fqw) / fqw.sum()
    got_f, se_f = f.values[floor_rows], f.stderr[floor_rows]
    assert np.all(np.abs(got_f - want_f) < Z * se_f + 2e-3 * want_f)


def _checker_alpha(path, n=4):
    """RGBA PNG: alpha a n x n checkerboard (opaque cells where (i + j) is even)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = ((i + j) % 2 == 0).astype(float)
    img = np.ones((n, n, 4))
    img[..., 3] = a
    write_image(path, img)
    return a   # a[row from top, column]


def test_cut_out_card_casts_the_shadow_of_its_alpha(tmp_path):
    """A card with a checkerboard opacity (threshold 0.5) between a near-point distant light
    and a floor: floor elements under opaque cells are black, the others rho * E exactly."""
    from pxr import UsdGeom, UsdLux

    a = _checker_alpha(tmp_path / "mask.png")

    def sun(stage):
        light = UsdLux.DistantLight.Define(stage, "/World/sun")
        light.CreateAngleAttr(0.01)
        light.CreateIntensityAttr(3.0)
        UsdGeom.Xformable(light).AddRotateXOp().Set(-90.0)   # shining along -y

    card = [(-0.5, 0.2, 0.5), (0.5, 0.2, 0.5), (0.5, 0.2, -0.5), (-0.5, 0.2, -0.5)]
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5)),
              dict(name="card", faces=[card], albedo=(0, 0, 0), st=FLOOR_ST,
                   opacityThreshold=0.5,
                   textures={"opacity": dict(file="mask.png", output="a", wrapS="clamp",
                                             wrapT="clamp", sourceColorSpace="raw")})]
    path = write_stage(tmp_path / "card.usda", meshes, [sun])
    res = usdrad.bake(path, write=False, level=2, samples=64, seed=4, progress=False)
    scene, el, f = res.scene, res.elements, res.field
    rows = np.flatnonzero(scene.prim[el.patch] == 0)
    c = mesh.evaluate(scene, el.take(rows), np.full((rows.size, 1, 2), 0.5)).x[:, 0]
    col = np.clip(((c[:, 0] + 0.5) * 4).astype(int), 0, 3)       # s = x + 0.5
    row = np.clip(((c[:, 2] + 0.5) * 4).astype(int), 0, 3)       # 1 - t = z + 0.5
    opaque = a[row, col] > 0.5
    light = scene.lights[0]
    e = light.radiance * np.pi * (1 - light.cos_half**2)
    b, se = f.values[rows], f.stderr[rows]
    assert opaque.sum() == 8
    assert np.all(b[opaque] == 0)
    assert np.all(np.abs(b[~opaque] - 0.5 * e) < Z * se[~opaque] + 1e-9)


def test_texture_inside_a_usdz_package(tmp_path):
    """The same stage and texture, packaged into a .usdz: the same bake, bit for bit, and
    not the grey of a missing texture."""
    from pxr import UsdUtils

    d = tmp_path / "pkg"
    d.mkdir()
    _gradient_png(d / "grad.png")
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5),
                   st=FLOOR_ST, textures={"diffuseColor": dict(file="./grad.png",
                                                               wrapS="clamp", wrapT="clamp")}),
              dict(name="lamp", faces=[LAMP], albedo=(0, 0, 0), emission=(2, 2, 2))]
    src = write_stage(d / "floor.usda", meshes)
    pkg = str(tmp_path / "floor.usdz")
    assert UsdUtils.CreateNewUsdzPackage(src, pkg)
    os.remove(d / "grad.png")   # only the package's copy remains
    kw = dict(write=False, level=1, samples=16, seed=5, progress=False)
    got = usdrad.bake(pkg, **kw)
    _gradient_png(d / "grad.png")
    want = usdrad.bake(src, **kw)
    assert not any("grad.png" in w for w in got.warnings)
    np.testing.assert_array_equal(got.field.values, want.field.values)
    assert got.scene.textures.files[0].endswith("floor.usdz[grad.png]")


# ------------------------------------------------------------------ compiled vs numpy

def test_compiled_paths_equal_the_numpy_reference_with_textures(tmp_path):
    """Textured albedo, a textured emitter and a cut-out card in one scene: the compiled
    kernels and the numpy reference agree path by path (and irradiance too)."""
    _gradient_png(tmp_path / "grad.png")
    _checker_alpha(tmp_path / "mask.png")
    write_image(tmp_path / "glow.exr", np.random.default_rng(1).uniform(0.5, 2, (4, 4, 3)),
                bits=32)
    card = [(-0.3, 0.4, 0.3), (0.3, 0.4, 0.3), (0.3, 0.4, -0.3), (-0.3, 0.4, -0.3)]
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5),
                   st=FLOOR_ST, textures={"diffuseColor": dict(file="grad.png")}),
              dict(name="wall", faces=[square(0, 0.5, -0.5, 1.0, axis="z")],
                   albedo=(0.6, 0.4, 0.3)),
              dict(name="card", faces=[card], albedo=(0.7, 0.7, 0.7), st=FLOOR_ST,
                   opacityThreshold=0.5, textures={"opacity": dict(
                       file="mask.png", output="a", sourceColorSpace="raw")}),
              dict(name="lamp", faces=[LAMP], albedo=(0.3, 0.3, 0.3), emission=(1, 1, 1),
                   st=FLOOR_ST, textures={"emissiveColor": dict(file="glow.exr")})]
    scene = read_stage(write_stage(tmp_path / "all.usda", meshes))
    eng = Engine.build(scene)
    assert eng.surface.cutouts and eng.emitters.tri_textured.any()
    el = mesh.uniform(scene, 2)
    streams = element_streams(5, el.patch, el.code)
    st, x, normal, _, paths = pathtrace.sample_points(scene, el, streams, 8)
    uv = element_uv(el, st).reshape(-1, 2)
    args = (x.reshape(-1, 3), normal.reshape(-1, 3), np.repeat(el.patch, 8), paths.ravel())
    ga, gb = np.zeros((args[0].shape[0], 3)), np.zeros((args[0].shape[0], 3))
    a = trace_paths_numpy(eng, *args, None, None, uv, ga)
    for e in (eng, replace(eng, chunk=97)):
        b = trace_paths_compiled(e, *args, None, None, uv, gb)
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(gb, ga, rtol=1e-9, atol=1e-12)
    assert np.any(gb[np.repeat(scene.texture[el.patch, 0] >= 0, 8)] > 0)


# ------------------------------------------------------------------ bad input

def _one_textured(tmp_path, tex=None, st=FLOOR_ST, **extra):
    meshes = [dict(name="floor", faces=[square(0, 0, 0, 1.0)], albedo=(0.5, 0.5, 0.5), st=st,
                   textures={"diffuseColor": {"file": "grad.png", **(tex or {})}}, **extra),
              dict(name="lamp", faces=[LAMP], albedo=(0, 0, 0), emission=(2, 2, 2))]
    return write_stage(tmp_path / "bad.usda", meshes)


def _warned(res, *words):
    hits = [w for w in res.warnings if all(x in w for x in words)]
    assert hits, res.warnings
    return hits[0]


def test_missing_texture_warns_and_uses_its_fallback(tmp_path):
    path = _one_textured(tmp_path, dict(fallback=(0.3, 0.2, 0.1, 1)))
    res = usdrad.bake(path, write=False, level=0, samples=4, progress=False)
    w = _warned(res, "grad.png", "not found", "/World/floor", "/World/Looks/m0")
    assert w.startswith(path) and "(0.3, 0.2, 0.1, 1)" in w
    lookup = res.scene.textures.lookup(np.zeros(1, np.int64), np.array([[0.5, 0.5]]))
    np.testing.assert_allclose(lookup[0], [0.3, 0.2, 0.1])


@pytest.mark.parametrize("content,why", [(b"not an image at all", "not a readable image")])
def test_unreadable_texture_warns(tmp_path, content, why):
    (tmp_path / "grad.png").write_bytes(content)
    res = usdrad.bake(_one_textured(tmp_path), write=False, level=0, samples=4, progress=False)
    _warned(res, "grad.png", why, "/World/floor", "/World/Looks/m0")


def test_nan_texels_unknown_wrap_and_bad_st_warn(tmp_path):
    img = np.full((2, 2, 3), 0.5, np.float32)
    img[0, 0, 1] = np.nan
    write_image(tmp_path / "nan.exr", img, bits=32)
    res = usdrad.bake(_one_textured(tmp_path, dict(file="nan.exr", wrapS="sideways"),
                                    st=FLOOR_ST[:3]),
                      write=False, level=0, samples=4, progress=False)
    _warned(res, "nan.exr", "1 NaN or infinite texels", "/World/Looks/m0")
    _warned(res, "unknown wrap mode 'sideways'", "/World/floor")
    _warned(res, "primvar 'st' has 3 values", "/World/floor", "/World/Looks/m0")
    assert np.all(np.isfinite(res.field.values))


def test_no_st_connection_warns(tmp_path):
    _gradient_png(tmp_path / "grad.png")
    res = usdrad.bake(_one_textured(tmp_path, dict(st=False)), write=False, level=0, samples=4,
                      progress=False)
    _warned(res, "has no st connection", "/World/floor", "/World/Looks/m0")


def test_texel_albedo_of_one_is_clamped_with_a_warning(tmp_path):
    write_image(tmp_path / "grad.png", np.ones((2, 2, 3)))
    res = usdrad.bake(_one_textured(tmp_path), write=False, level=0, samples=4, progress=False)
    _warned(res, "100 % of texels give albedo above 0.99", "clamped")
    assert np.all(res.field.values[0] < 0.99 * 3)


# ------------------------------------------------------------------ networks

def _lookup(scene, prim, col, st):
    b = scene.texture[scene.prim == prim][0, col]
    assert b >= 0
    return scene.textures.lookup(np.full(len(st), b), np.asarray(st, float))


def test_transform2d_token_varname_and_a_default_under_the_connection(tmp_path):
    """UsdTransform2d between reader and texture (scale, rotation, translation), varname
    authored as a token, and an authored diffuseColor of (1, 1, 1) under the live connection:
    the bake is not refused and the texture, not the default, is the albedo."""
    tex = _gradient_png(tmp_path / "grad.png")
    path = _one_textured(tmp_path, dict(token=True, wrapS="repeat", wrapT="repeat",
                                        transform=(90.0, (2.0, 1.0), (0.25, 0.0))))
    from pxr import Gf, Usd, UsdShade

    stage = Usd.Stage.Open(path)
    UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/m0/s")).GetInput("diffuseColor").Set(
        Gf.Vec3f(1, 1, 1))
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    st = np.array([[0.1, 0.2], [0.3, 0.7], [0.8, 0.45]])
    # in * scale * rotate(90) + translation: (s, t) -> (-t, 2 s) + (0.25, 0)
    moved = np.stack([-st[:, 1] + 0.25, 2 * st[:, 0]], 1) % 1.0
    np.testing.assert_allclose(_lookup(scene, 0, 0, st), _bilinear_ref(
        tex, moved[:, 0], moved[:, 1], wrap="repeat"), atol=1e-6)
    assert np.all(scene.albedo[scene.prim == 0] < 0.99)


def _mtlx_stage(tmp_path, surface="ND_standard_surface_surfaceshader", mtlx_ref=False,
                multiply=None):
    from pxr import Gf, Sdf, Usd, UsdShade

    path = _one_textured(tmp_path)
    stage = Usd.Stage.Open(path)
    t = Sdf.ValueTypeNames
    mat = UsdShade.Material.Define(stage, "/World/Looks/mx")
    sh = UsdShade.Shader.Define(stage, "/World/Looks/mx/surf")
    sh.CreateIdAttr(surface)
    pbr = "open_pbr" in surface
    sh.CreateInput("base_weight" if pbr else "base", t.Float).Set(0.8)
    img = UsdShade.Shader.Define(stage, "/World/Looks/mx/img")
    img.CreateIdAttr("ND_image_color3")
    f = img.CreateInput("file", t.Asset)
    f.Set("grad.png")
    f.GetAttr().SetColorSpace("srgb_texture")
    img.CreateInput("uaddressmode", t.String).Set("clamp")
    img.CreateInput("vaddressmode", t.String).Set("clamp")
    tc = UsdShade.Shader.Define(stage, "/World/Looks/mx/uv")
    tc.CreateIdAttr("ND_texcoord_vector2")
    img.CreateInput("texcoord", t.Float2).ConnectToSource(tc.CreateOutput("out", t.Float2))
    bc = sh.CreateInput("base_color", t.Color3f)
    bc.Set(Gf.Vec3f(1, 1, 1))
    out = img.CreateOutput("out", t.Color3f)
    if multiply is not None:
        mul = UsdShade.Shader.Define(stage, "/World/Looks/mx/mul")
        mul.CreateIdAttr("ND_multiply_color3")
        mul.CreateInput("in1", t.Color3f).ConnectToSource(out)
        mul.CreateInput("in2", t.Color3f).Set(Gf.Vec3f(*multiply))
        out = mul.CreateOutput("out", t.Color3f)
    bc.ConnectToSource(out)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.CreateOutput("out", t.Token))
    floor = stage.GetPrimAtPath("/World/floor")
    UsdShade.MaterialBindingAPI(floor).Bind(mat)
    if mtlx_ref:
        lamp_mat = UsdShade.Material.Define(stage, "/World/Looks/ext")
        lamp_mat.GetPrim().GetReferences().AddReference("library.mtlx", "/MaterialX/Materials/M")
        UsdShade.MaterialBindingAPI(floor).Bind(lamp_mat)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("surface,multiply", [
    ("ND_standard_surface_surfaceshader", None), ("ND_open_pbr_surface_surfaceshader", None),
    ("ND_standard_surface_surfaceshader", (0.5, 1.0, 0.25))])
def test_materialx_image_drives_base_color_times_base(tmp_path, surface, multiply):
    """An image node (through a constant multiply) into base_color, times base: the albedo."""
    tex = _gradient_png(tmp_path / "grad.png")
    scene = read_stage(_mtlx_stage(tmp_path, surface, multiply=multiply))
    st = np.array([[0.2, 0.3], [0.9, 0.6]])
    k = 0.8 * np.asarray(multiply if multiply else (1.0, 1.0, 1.0))
    np.testing.assert_allclose(_lookup(scene, 0, 0, st), k * _bilinear_ref(
        tex, st[:, 0], st[:, 1]), atol=1e-6)


def test_a_mtlx_file_reference_warns_once_per_material(tmp_path):
    _gradient_png(tmp_path / "grad.png")
    path = _mtlx_stage(tmp_path, mtlx_ref=True)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = read_stage(path)
    w = [x for x in scene.warnings if "library.mtlx" in x]
    assert len(w) == 1 and "/World/Looks/ext" in w[0] and "/World/floor" in w[0]
    # library.mtlx does not exist: nothing composed it (a bake refuses the missing file)
    assert "not composed" in w[0] and "0.18 fallback" in w[0]


def test_udim_tiles_are_read_by_their_st(tmp_path):
    write_image(tmp_path / "tile.1001.png", np.full((2, 2, 3), 0.2))
    write_image(tmp_path / "tile.1002.png", np.full((2, 2, 3), 0.6))
    write_image(tmp_path / "tile.1011.png", np.full((2, 2, 3), 0.4))
    scene = read_stage(_one_textured(tmp_path, dict(file="tile.<UDIM>.png",
                                                    sourceColorSpace="raw")))
    got = _lookup(scene, 0, 0, [[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [2.5, 0.5]])[:, 0]
    np.testing.assert_allclose(got, [0.2, 0.6, 0.4, 0.0], atol=1e-6)   # tile 1003: black
    assert len(scene.textures.files) == 3


def test_st_of_a_wrong_type_warns_and_uses_the_fallback(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    _gradient_png(tmp_path / "grad.png")
    path = _one_textured(tmp_path)
    stage = Usd.Stage.Open(path)
    prim = stage.GetPrimAtPath("/World/floor")
    prim.RemoveProperty("primvars:st")
    UsdGeom.PrimvarsAPI(prim).CreatePrimvar("st", Sdf.ValueTypeNames.IntArray,
                                            UsdGeom.Tokens.faceVarying).Set([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    scene = read_stage(path)
    assert any("primvar 'st' is int[], not a float2" in w and "/World/Looks/m0" in w
               for w in scene.warnings), scene.warnings
    assert np.all(scene.st[scene.prim == 0] == 0)


def test_render_draws_textured_prims_at_texel_resolution(tmp_path):
    """One element per patch, so element by element the floor is one colour; at texel
    resolution (E + rho x irradiance) its red follows the texture's s gradient across the
    picture, and the mean matches the element's B (the irradiance is the same light)."""
    from usdrad import bakelayer, render

    _gradient_png(tmp_path / "grad.png")
    path = _one_textured(tmp_path, dict(wrapS="clamp", wrapT="clamp"))
    out = str(tmp_path / "bake.usda")
    usdrad.bake(path, out, level=0, samples=64, seed=0, progress=False)
    pics = [render.render_files(path, [out], str(tmp_path / f"{k}.png"), exr=False, width=96,
                                textures=k == "tex") for k in ("tex", "flat")]
    assert "texel resolution" in render.textured_from_layer(
        bakelayer.read_bake(out, path)).label
    floor = [p.images[0].face == 0 for p in pics]      # the floor's one face, drawn first
    assert all(m.sum() > 500 for m in floor)
    red = [p.images[0].radiance[..., 0][m] for p, m in zip(pics, floor)]
    blue = [p.images[0].radiance[..., 2][m] for p, m in zip(pics, floor)]
    assert np.ptp(red[1] / blue[1]) < 1e-5               # flat: one value per element
    assert np.ptp(red[0] / blue[0]) > 1.0                # textured: the gradient shows
    assert abs(np.mean(blue[0]) / np.mean(blue[1]) - 1) < 0.05
