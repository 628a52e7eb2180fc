"""Shading networks into what transport reads: a constant or a texture binding for each of
albedo, emission and cut-out opacity.

Read (docs/materials.md lists every input and node and the warning the others get):

* ``UsdPreviewSurface``: ``diffuseColor``, ``emissiveColor``, ``opacity`` with
  ``opacityThreshold`` (a cut-out mask);
* MaterialX ``standard_surface`` (``base_color x base``, ``emission_color x emission``),
  ``open_pbr_surface`` (``base_color x base_weight``, ``emission_color x
  emission_luminance``) and ``gltf_pbr`` (``base_color``, ``emissive x emissive_strength``,
  ``alpha`` cut-outs in mask mode) encoded as UsdShade, or read from ``.mtlx`` documents
  (:mod:`usdrad.usd.mtlx` composes them as UsdShade prims);
* metals: the diffuse albedo is ``(1 - metallic) x`` the base colour (UsdPreviewSurface
  ``metallic``, standard_surface ``metalness``, OpenPBR ``base_metalness``, glTF
  ``metallic``), either or both from textures (two textures are multiplied texel by texel);
* a constant albedo of exactly 1 is clamped to 0.99 with a warning, as texels are;
* driving them: ``UsdUVTexture`` (file, st, wrapS/T, scale, bias, fallback,
  sourceColorSpace, outputs rgb/r/g/b/a, ``<UDIM>``), MaterialX ``image``/``tiledimage``
  nodes, ``UsdPrimvarReader_float3`` (a per-face colour primvar); st from
  ``UsdPrimvarReader_float2`` (varname as string or token), MaterialX ``texcoord`` /
  ``geompropvalue``, through ``UsdTransform2d``.

An authored default under a live connection is never the value: a texture that cannot be
read gives its own ``fallback`` (with a warning naming file, prim and material), a node
usdrad does not read gives the input's specification fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, UsdGeom, UsdShade

from ..errors import UsdradError
from ..texture import (
    BF_BIAS,
    BF_FALLBACK,
    BF_GAIN,
    BF_HI,
    BF_LO,
    BF_SCALE,
    BF_THRESHOLD,
    BF_XFORM,
    BI_CHANNEL,
    BI_IMAGE,
    BI_UDIM_COUNT,
    BI_UDIM_FIRST,
    BI_WRAP_S,
    BI_WRAP_T,
    CHANNELS,
    WRAPS,
    TextureTable,
    build_table,
    default_binding_row,
    mip_pyramid,
)
from .images import MAX_LOADED, UDIM, linearize, read_image, resolve_in_layer, udim_tiles
from .warnings import Warnings

#: Texel albedo is clamped to this (textures often hold 1.0 white; rho >= 1 never converges).
ALBEDO_CLAMP = 0.99
FALLBACK_ALBEDO = 0.18
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
_TEXTURE_IDS = ("UsdUVTexture", "ND_UsdUVTexture", "ND_UsdUVTexture_23")
_MTLX_IMAGE = ("ND_image_", "ND_tiledimage_")
_PREVIEW_IDS = ("UsdPreviewSurface", "ND_UsdPreviewSurface_surfaceshader")
_MTLX_ADDRESS = {"constant": "black", "clamp": "clamp", "periodic": "repeat", "mirror": "mirror"}


@dataclass
class Channel:
    """How one surface quantity is produced: ``constant`` (3,) (for a texture, the mean of
    its level 0, for checks and smoothing groups), a ``binding`` row of the texture table,
    ``st`` (the primvar its coordinates come from; None: the constant ``st_value``), or a
    per-face colour ``primvar``."""

    constant: np.ndarray
    binding: int = -1
    st: str | None = None
    st_value: tuple = (0.0, 0.0)
    primvar: str | None = None


@dataclass
class Material:
    """A bound material as transport reads it (``emission`` is exitance, pi x radiance)."""

    path: str
    albedo: Channel
    emission: Channel
    opacity: Channel | None = None      # a cut-out mask, or None: opaque
    textured: bool = False
    st_names: set = field(default_factory=set)


def _vec(v, n, default) -> np.ndarray:
    """``v`` as n floats: a scalar repeats, a short vector is completed from ``default``,
    anything unreadable (a wrong type) gives ``default``."""
    d = np.resize(np.array(default, float).ravel(), n)
    if v is None:
        return d
    try:
        a = np.array(v, float).ravel()
    except (TypeError, ValueError):
        return d
    if a.size == 1:
        return np.full(n, float(a[0]))
    out = d.copy()
    out[:min(n, a.size)] = a[:n]
    return out


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in np.ravel(v)) + ")"


def _compose(outer, inner):
    """Affine st maps (6,) ``outer o inner``."""
    a, b, c, d, e, f = outer
    p, q, r, s, t, u = inner
    return (a * p + b * s, a * q + b * t, a * r + b * u + c,
            d * p + e * s, d * q + e * t, d * r + e * u + f)


def _source(inp):
    """What feeds a connected input: ("value", v) for an interface value, ("output",
    shader, output name) for a shader output, or None."""
    if not inp or not inp.HasConnectedSource():
        return None
    for a in inp.GetValueProducingAttributes():
        if UsdShade.Output.IsOutput(a):
            return ("output", UsdShade.Shader(a.GetPrim()), UsdShade.Output(a).GetBaseName())
        if UsdShade.Input.IsInput(a):
            v = a.Get()
            if v is not None:
                return ("value", v)
    return None


def _value(shader, name, default=None):
    """An input's value (following interface connections); ``default`` when unauthored."""
    inp = shader.GetInput(name)
    if not inp:
        return default
    src = _source(inp)
    if src is not None and src[0] == "value":
        return src[1]
    v = inp.Get()
    return default if v is None else v


class Shading:
    """Resolves materials and collects their textures into one :class:`TextureTable`."""

    def __init__(self, path: str):
        self.path = path
        self.images: list[np.ndarray] = []
        self.files: list[str] = []
        self._image_at: dict = {}
        self.bind_i: list[np.ndarray] = []
        self.bind_f: list[np.ndarray] = []
        self.names: list[str] = []
        self.udim: list[tuple[int, int]] = []
        self._materials: dict = {}
        self._bindings: dict = {}
        self._products: dict = {}
        self._means: dict = {}

    # ------------------------------------------------------------------ materials

    def material(self, material, warn: Warnings, prim: str) -> Material | None:
        """The bound material as transport reads it, or None without a usable surface."""
        if not material:
            return None
        key = str(material.GetPath())
        if key not in self._materials:
            self._materials[key] = self._resolve(material, warn, prim)
        return self._materials[key]

    def _resolve(self, material, warn, prim) -> Material | None:
        mpath = str(material.GetPath())
        shader = None
        for ctx in ("", "mtlx", "ri"):
            src = material.ComputeSurfaceSource(ctx)
            if src and src[0]:
                shader = UsdShade.Shader(src[0].GetPrim())
                break
        if shader is None:
            mtlx = _mtlx_reference(material.GetPrim())
            if mtlx:
                warn.once(f"mtlx:{mpath}", prim, f"material {mpath} references {mtlx} (a MaterialX "
                          "file) that was not composed (missing, unreadable or inside an "
                          "instance); using displayColor or the 0.18 fallback")
            return None
        sid = shader.GetIdAttr().Get() or ""
        ctx = (mpath, prim, warn)
        if sid in _PREVIEW_IDS:
            albedo = self._channel(shader, "diffuseColor", (FALLBACK_ALBEDO,) * 3, "albedo", ctx)
            emission = self._channel(shader, "emissiveColor", (0.0, 0.0, 0.0), "emission", ctx)
            opacity = self._opacity(shader, ctx)
            specular = int(np.ravel(_vec(_value(shader, "useSpecularWorkflow"), 1, (0,)))[0])
            factors = [] if specular else [("metallic", 0.0)]
        elif sid.startswith("ND_standard_surface") or sid.startswith("ND_open_pbr_surface"):
            pbr = sid.startswith("ND_open_pbr")
            albedo = self._weighted(shader, "base_color", (0.8, 0.8, 0.8),
                                    "base_weight" if pbr else "base", 1.0, "albedo", ctx)
            emission = self._weighted(shader, "emission_color", (1.0, 1.0, 1.0),
                                      "emission_luminance" if pbr else "emission", 0.0,
                                      "emission", ctx)
            opacity = self._opacity(shader, ctx, "geometry_opacity" if pbr else "opacity", 0.0)
            factors = [("base_metalness", 0.0), ("transmission_weight", 0.0)] if pbr else \
                [("metalness", 0.0), ("transmission", 0.0)]
        elif sid.startswith("ND_gltf_pbr"):
            albedo = self._channel(shader, "base_color", (1.0, 1.0, 1.0), "albedo", ctx)
            emission = self._weighted(shader, "emissive", (0.0, 0.0, 0.0), "emissive_strength",
                                      1.0, "emission", ctx)
            mode = int(np.ravel(_vec(_value(shader, "alpha_mode"), 1, (0,)))[0])
            cutoff = float(np.ravel(_vec(_value(shader, "alpha_cutoff"), 1, (0.5,)))[0])
            opacity = None if mode == 0 else self._opacity(
                shader, ctx, "alpha", cutoff if mode == 1 else 0.0)
            # glTF's metallicFactor defaults to 1
            factors = [("metallic", 1.0), ("transmission", 0.0)]
        else:
            warn.once("shader", prim, f"surface shader {shader.GetPath()} ({sid or 'no id'}) of "
                      f"material {mpath} is not UsdPreviewSurface, standard_surface, "
                      "open_pbr_surface or gltf_pbr; using displayColor or the 0.18 fallback")
            return None
        for name, default in factors:
            albedo = self._metallic(shader, albedo, name, default, ctx)
        self._white(albedo, ctx)
        chans = [c for c in (albedo, emission, opacity) if c is not None]
        m = Material(mpath, albedo, emission, opacity,
                     textured=any(c.binding >= 0 for c in chans),
                     st_names={c.st for c in chans if c.binding >= 0 and c.st})
        return m

    def _white(self, albedo: Channel, ctx) -> None:
        """A constant albedo of exactly 1 (white paper, a (1, 1, 1) default) is clamped to
        ALBEDO_CLAMP, as texels are; above 1 stays an error (materials.check_colors)."""
        mpath, prim, warn = ctx
        if albedo.binding >= 0 or albedo.primvar:
            return
        one = np.abs(albedo.constant - 1.0) <= 1e-6
        if np.any(one):
            was = albedo.constant.copy()
            albedo.constant = np.where(one, ALBEDO_CLAMP, albedo.constant)
            warn.once("albedo-one", prim, f"material {mpath}: albedo {_fmt(was)} is 1; clamped "
                      f"to {ALBEDO_CLAMP} (rho >= 1 never converges)")

    def _metallic(self, shader, albedo: Channel, name: str, default: float, ctx) -> Channel:
        """The diffuse albedo of a metallic workflow: (1 - metallic) x ``albedo``, with
        either factor or both from textures."""
        mpath, prim, warn = ctx
        inp = shader.GetInput(name)
        src = _source(inp) if inp else None
        if src is not None and src[0] == "output":
            if name.startswith("transmission"):
                warn.once("transmission", prim, f"{name} of material {mpath} is textured: usdrad "
                          f"bakes its diffuse part, (1 - {name}) x the base colour, and the "
                          "surface as opaque (light does not pass through)")
            metal = self._channel(shader, name, (default,) * 3, "metal", ctx)
            img = self.bind_i[metal.binding][BI_IMAGE] if metal.binding >= 0 else -1
            udim = self.bind_i[metal.binding][BI_UDIM_COUNT] if metal.binding >= 0 else 0
            if img >= 0 and not udim:
                return self._metal_texture(albedo, metal, name, ctx)
            m = float(np.mean(metal.constant))
        else:
            v = src[1] if src is not None else (inp.Get() if inp else None)
            m = float(np.ravel(_vec(v, 1, (default,)))[0])
        k = 1.0 - min(max(m, 0.0), 1.0)
        if k == 1.0:
            return albedo
        if name.startswith("transmission"):
            warn.once("transmission", prim, f"{name} of material {mpath} is {m:.4g}: usdrad "
                      f"bakes its diffuse part, (1 - {name}) x the base colour, and the surface "
                      "as opaque (light does not pass through)")
        albedo.constant = albedo.constant * k
        if albedo.binding >= 0:
            self.bind_f[albedo.binding][BF_GAIN:BF_GAIN + 3] *= k
        elif albedo.primvar:
            warn.once("metal-primvar", prim, f"{name} of material {mpath} is {m:.4g} but its "
                      f"colour comes from primvar {albedo.primvar!r}; usdrad reads the "
                      "primvar's colour without the (1 - metallic) factor")
        return albedo

    def _metal_texture(self, albedo: Channel, metal: Channel, name: str, ctx) -> Channel:
        """(1 - metallic texture) x albedo: a constant albedo becomes the gain of the metallic
        binding turned into 1 - m; a textured one is multiplied texel by texel."""
        mpath, prim, warn = ctx
        b = metal.binding
        bi, bf = self.bind_i[b], self.bind_f[b]
        where = f"{name} of material {mpath}"
        if albedo.binding >= 0 and self.bind_i[albedo.binding][BI_UDIM_COUNT]:
            warn.once("metal-udim", prim, f"{where}: the base colour is a UDIM set; usdrad "
                      "reads metallic at its mean")
            return self._metallic_constant(albedo, float(np.mean(metal.constant)))
        if albedo.binding < 0 or self.bind_i[albedo.binding][BI_IMAGE] < 0:
            if albedo.primvar:
                return self._metallic_constant(albedo, float(np.mean(metal.constant)))
            g = bf[BF_GAIN:BF_GAIN + 3].copy()
            g4 = np.concatenate([g, g[:1]])
            # 1 - g (p s + b) = p (-g s) + (1 - g b); the fallback is not scaled or biased
            bf[BF_SCALE:BF_SCALE + 4] = -g4 * bf[BF_SCALE:BF_SCALE + 4]
            bf[BF_BIAS:BF_BIAS + 4] = 1.0 - g4 * bf[BF_BIAS:BF_BIAS + 4]
            bf[BF_FALLBACK:BF_FALLBACK + 4] = 1.0 - g4 * bf[BF_FALLBACK:BF_FALLBACK + 4]
            if albedo.binding >= 0:     # an unreadable albedo texture: its fallback's colour
                c = self.mean(albedo.binding)
                self.bind_i[albedo.binding][BI_IMAGE] = -1
            else:
                c = albedo.constant
            bf[BF_GAIN:BF_GAIN + 3] = c
            bf[BF_LO], bf[BF_HI] = 0.0, ALBEDO_CLAMP
            self.names[b] = f"{mpath}.albedo"
            self._check_albedo(b, where, ctx)
            return Channel(self.mean(b), b, metal.st, metal.st_value)
        a = albedo.binding
        if (albedo.st or None) != (metal.st or None):
            warn.once("metal-st", prim, f"{where}: the metallic and base colour textures read "
                      "different primvars; usdrad reads metallic at its mean")
            return self._metallic_constant(albedo, float(np.mean(metal.constant)))
        bia, bfa = self.bind_i[a], self.bind_f[a]
        # the same two textures under another material (or another copy of it): one product
        key = (bia.tobytes(), bfa[:BF_GAIN].tobytes(), bi.tobytes(), bf.tobytes())
        if key not in self._products:
            base = self.images[bia[BI_IMAGE]]
            h, w = base.shape[:2]
            vm = self._values_at_texels(b, a, w, h)
            if vm is None:
                warn.once("metal-st", prim, f"{where}: the base colour texture's st transform "
                          "is singular; usdrad reads it at its mean")
                return self._metallic_constant(albedo, float(np.mean(metal.constant)))
            prod = np.ones((h * w, 4), np.float32)
            prod[:, :3] = self._raw_values(a, base.reshape(-1, 4)) * (1.0 - np.clip(vm, 0, 1))
            self.images.append(prod.reshape(h, w, 4))
            self.files.append(f"{self.files[bia[BI_IMAGE]]} x (1 - {self.files[bi[BI_IMAGE]]})")
            self._products[key] = len(self.images) - 1
        factors = (int(bia[BI_IMAGE]), int(bi[BI_IMAGE]))
        bia[BI_IMAGE] = self._products[key]
        bia[BI_CHANNEL] = CHANNELS["rgb"]
        bfa[BF_SCALE:BF_SCALE + 4] = 1.0
        bfa[BF_BIAS:BF_BIAS + 4] = 0.0
        bi[BI_IMAGE] = -1      # the metallic binding itself is no longer read
        for i in factors:      # memory: a factor no binding reads any more is let go
            if i != bia[BI_IMAGE] and not self._read_by_a_binding(i):
                self.images[i] = None
        albedo.constant = self.mean(a)
        return albedo

    def _read_by_a_binding(self, image: int) -> bool:
        return any(int(bi[BI_IMAGE]) == image for bi in self.bind_i) or \
            any(i == image for _, i in self.udim)

    def _metallic_constant(self, albedo: Channel, m: float) -> Channel:
        k = 1.0 - min(max(m, 0.0), 1.0)
        albedo.constant = albedo.constant * k
        if albedo.binding >= 0:
            self.bind_f[albedo.binding][BF_GAIN:BF_GAIN + 3] *= k
        return albedo

    def _values_at_texels(self, b: int, a: int, w: int, h: int) -> np.ndarray | None:
        """Binding ``b``'s values (gain included) at the texel centres of binding ``a``'s
        image (w x h), mapped back through ``a``'s st transform: (h w, 3), or None when that
        transform cannot be inverted."""
        bi, bf = self.bind_i[b], self.bind_f[b]
        other = self.images[bi[BI_IMAGE]]
        xa, xb = self.bind_f[a][BF_XFORM:BF_XFORM + 6], bf[BF_XFORM:BF_XFORM + 6]
        same = other.shape[:2] == (h, w) and np.array_equal(xa, xb) and \
            np.array_equal(self.bind_i[a][[BI_WRAP_S, BI_WRAP_T]], bi[[BI_WRAP_S, BI_WRAP_T]])
        if same:
            return self._raw_values(b, other.reshape(-1, 4)) * bf[BF_GAIN:BF_GAIN + 3]
        m = np.array([[xa[0], xa[1]], [xa[3], xa[4]]])
        if abs(np.linalg.det(m)) < 1e-12:
            return None
        # texel centres in a's image space (st (0, 0) is the lower-left corner, row 0 the top)
        s2, t2 = np.meshgrid((np.arange(w) + 0.5) / w, 1.0 - (np.arange(h) + 0.5) / h)
        st2 = np.stack([s2.ravel() - xa[2], t2.ravel() - xa[5]], 1)
        st = st2 @ np.linalg.inv(m).T
        bi1, bf1 = bi.copy(), bf.copy()
        bi1[BI_IMAGE] = 0
        table = build_table([other], ["metal"], bi1[None], bf1[None],
                            np.zeros((0, 2), np.int64), ["metal"])
        return table.lookup(np.zeros(len(st), np.int64), st)

    def _channel(self, shader, name, fallback, kind, ctx, gain=1.0) -> Channel:
        """One UsdPreviewSurface-style colour input (constant, texture or primvar reader)."""
        mpath, prim, warn = ctx
        inp = shader.GetInput(name)
        scale = math.pi if kind == "emission" else 1.0
        if not inp:
            return Channel(scale * gain * np.array(fallback, float))
        src = _source(inp)
        if src is None:
            v = inp.Get()
            return Channel(scale * gain * _vec(v, 3, fallback))
        if src[0] == "value":
            return Channel(scale * gain * _vec(src[1], 3, fallback))
        _, node, output = src
        nid = node.GetIdAttr().Get() or ""
        if nid in _TEXTURE_IDS or nid.startswith(_MTLX_IMAGE + ("ND_UsdUVTexture",)):
            return self._texture(node, output, kind, scale * gain * np.ones(3), ctx, name)
        if nid.startswith("ND_multiply_"):
            # a texture times a constant: the constant joins the gain
            feeds = [(k, _source(node.GetInput(k))) for k in ("in1", "in2")
                     if node.GetInput(k)]
            live = [k for k, f in feeds if f is not None and f[0] == "output"]
            if len(live) == 1:
                other = "in2" if live[0] == "in1" else "in1"
                c = _vec(_value(node, other), 3, (1.0, 1.0, 1.0))
                ch = self._channel(node, live[0], fallback, kind, ctx, gain=1.0)
                ch.constant = ch.constant * gain * c
                if ch.binding >= 0:
                    self.bind_f[ch.binding][BF_GAIN:BF_GAIN + 3] *= gain * c
                return ch
        if nid.startswith("UsdPrimvarReader_float3") or nid.startswith("ND_geompropvalue_color3"):
            var = _value(node, "varname" if nid.startswith("Usd") else "geomprop", "")
            fb = _vec(_value(node, "fallback" if nid.startswith("Usd") else "default"), 3,
                      fallback)
            return Channel(scale * gain * fb, primvar=str(var) or None)
        warn.once(f"node:{nid}", prim, f"{name} of material {mpath} is driven by "
                  f"{node.GetPath()} ({nid or 'no id'}), which usdrad does not evaluate; using "
                  f"the input's fallback {_fmt(fallback)}")
        return Channel(scale * gain * np.array(fallback, float))

    def _weighted(self, shader, color, color_default, weight, weight_default, kind, ctx):
        """MaterialX ``color x weight`` with either factor (not both) from a texture."""
        mpath, prim, warn = ctx
        w_src = _source(shader.GetInput(weight)) if shader.GetInput(weight) else None
        if w_src is not None and w_src[0] == "output":
            c = _vec(_value(shader, color), 3, color_default)
            if _source(shader.GetInput(color)) is not None and \
                    _source(shader.GetInput(color))[0] == "output":
                warn.once("two-textures", prim, f"{color} and {weight} of material {mpath} are "
                          f"both textured; usdrad reads the {color} texture and {weight}'s "
                          "fallback")
                w = weight_default
                return self._channel(shader, color, color_default, kind, ctx, gain=w)
            ch = self._channel(shader, weight, (weight_default,) * 3, kind, ctx)
            if ch.binding >= 0:
                self.bind_f[ch.binding][BF_GAIN:BF_GAIN + 3] *= c
            ch.constant = ch.constant * c
            return ch
        w = float(np.ravel(_vec(_value(shader, weight), 1, (weight_default,)))[0])
        return self._channel(shader, color, color_default, kind, ctx, gain=w)

    def _opacity(self, shader, ctx, name: str = "opacity",
                 threshold: float | None = None) -> Channel | None:
        """A cut-out mask where the threshold (``opacityThreshold``, or glTF's
        ``alpha_cutoff`` in mask mode) is > 0; None (opaque) otherwise."""
        mpath, prim, warn = ctx
        preview = threshold is None
        if preview:
            threshold = float(_value(shader, "opacityThreshold", 0.0) or 0.0)
        inp = shader.GetInput(name)
        src = _source(inp) if inp else None
        textured = src is not None and src[0] == "output"
        const = None if textured else float(np.ravel(_vec(
            src[1] if src else (inp.Get() if inp else None), 1, (1.0,)))[0])
        if threshold <= 0:
            if textured or (const is not None and const < 1):
                how = (f"an opacityThreshold (translucency, opacityMode "
                       f"{_value(shader, 'opacityMode', 'transparent')})" if preview else
                       "a cut-out threshold (translucency)")
                warn.once("translucent", prim, f"{name} of material {mpath} is below one without "
                          f"{how}; usdrad bakes it opaque (only cut-outs let light through)")
            return None
        if not textured:
            if const >= threshold:
                return None
            bi, bf = default_binding_row()
            bf[BF_FALLBACK:BF_FALLBACK + 4] = const
            bf[BF_THRESHOLD] = threshold
            return Channel(np.full(3, const), self._add(bi, bf, f"{mpath}.opacity"))
        ch = self._channel(shader, name, (1.0, 1.0, 1.0), "opacity", ctx)
        if ch.binding >= 0:
            self.bind_f[ch.binding][BF_THRESHOLD] = threshold
        return ch

    # ------------------------------------------------------------------ textures

    def _add(self, bi, bf, name) -> int:
        self.bind_i.append(bi)
        self.bind_f.append(bf)
        self.names.append(name)
        return len(self.bind_i) - 1

    def _texture(self, node, output, kind, gain, ctx, input_name) -> Channel:
        """A binding for a texture node's output feeding ``kind``."""
        mpath, prim, warn = ctx
        nid = node.GetIdAttr().Get() or ""
        usd = nid in _TEXTURE_IDS or nid.startswith("ND_UsdUVTexture")
        where = f"{input_name} of material {mpath} ({node.GetPath()})"
        bi, bf = default_binding_row()
        if usd:
            channel = output if output in CHANNELS else "rgb"
            wraps = [str(_value(node, w, "useMetadata")) for w in ("wrapS", "wrapT")]
            bf[BF_SCALE:BF_SCALE + 4] = _vec(_value(node, "scale"), 4, (1, 1, 1, 1))
            bf[BF_BIAS:BF_BIAS + 4] = _vec(_value(node, "bias"), 4, (0, 0, 0, 0))
            bf[BF_FALLBACK:BF_FALLBACK + 4] = _vec(_value(node, "fallback"), 4, (0, 0, 0, 1))
            colorspace = str(_value(node, "sourceColorSpace", "auto"))
            st_input = node.GetInput("st")
        else:
            channel = "r" if nid.endswith("_float") else "rgb"
            wraps = [_MTLX_ADDRESS.get(str(_value(node, w, "periodic")), str(_value(node, w, "")))
                     for w in ("uaddressmode", "vaddressmode")]
            fb = _vec(_value(node, "default"), 4, (0, 0, 0, 0))
            bf[BF_FALLBACK:BF_FALLBACK + 4] = np.concatenate([fb[:3], [1.0]]) if fb.size >= 3 \
                else np.full(4, fb[0])
            fattr = node.GetInput("file").GetAttr() if node.GetInput("file") else None
            cs = fattr.GetColorSpace() if fattr else ""
            colorspace = "sRGB" if "srgb" in str(cs).lower() else "raw"
            st_input = node.GetInput("texcoord")
        for k, w in enumerate(wraps):
            if w != "useMetadata" and w not in WRAPS:
                warn.once(f"wrap:{w}", prim, f"{where}: unknown wrap mode {w!r} (black, clamp, "
                          "repeat, mirror, useMetadata); using black")
                wraps[k] = "black"
        bi[BI_CHANNEL] = CHANNELS[channel]
        bf[BF_GAIN:BF_GAIN + 3] = gain
        if kind == "albedo":
            bf[BF_LO], bf[BF_HI] = 0.0, ALBEDO_CLAMP
        elif kind == "emission":
            bf[BF_LO], bf[BF_HI] = 0.0, np.inf
        st_name, st_value, xform = self._st(st_input, usd, where, ctx)
        if not usd and nid.startswith("ND_tiledimage_"):
            tile = _vec(_value(node, "uvtiling"), 2, (1, 1))
            off = _vec(_value(node, "uvoffset"), 2, (0, 0))
            xform = _compose((tile[0], 0.0, off[0], 0.0, tile[1], off[1]), xform)
        bf[BF_XFORM:BF_XFORM + 6] = xform
        # the file
        fin = node.GetInput("file")
        asset = _value(node, "file")
        authored = asset.path if isinstance(asset, Sdf.AssetPath) else str(asset or "")
        resolved = asset.resolvedPath if isinstance(asset, Sdf.AssetPath) else ""
        if authored and not resolved and UDIM not in authored and fin:
            # a file authored as a string (not an asset): anchor it at its layer ourselves
            resolved = resolve_in_layer(authored, _authoring_layer(fin.GetAttr()))
        meta_wrap = None
        if not authored:
            warn.once("no-file", prim, f"{where} names no file; using the texture's fallback "
                      f"{_fmt(bf[BF_FALLBACK:BF_FALLBACK + 4])}")
        elif UDIM in authored:
            layer = _authoring_layer(fin.GetAttr()) if fin else None
            tiles = udim_tiles(authored, layer)
            first = len(self.udim)
            for tile, res in sorted(tiles.items()):
                img, mw = self._image(res, colorspace, kind, where, ctx, None)
                if img >= 0:
                    self.udim.append((tile, img))
                    meta_wrap = meta_wrap or mw
            bi[BI_UDIM_FIRST], bi[BI_UDIM_COUNT] = first, len(self.udim) - first
            if bi[BI_UDIM_COUNT] == 0:
                warn.once("missing-texture", prim, f"{where}: no tile of the UDIM set {authored} "
                          f"can be read; using the texture's fallback "
                          f"{_fmt(bf[BF_FALLBACK:BF_FALLBACK + 4])}")
            else:
                bi[BI_IMAGE] = self.udim[first][1]
        elif not resolved:
            warn.once("missing-texture", prim, f"{where}: texture file {authored} not found; "
                      f"using the texture's fallback {_fmt(bf[BF_FALLBACK:BF_FALLBACK + 4])}")
        else:
            img, meta_wrap = self._image(resolved, colorspace, kind, where, ctx,
                                         bf[BF_FALLBACK:BF_FALLBACK + 4])
            bi[BI_IMAGE] = img
        for k, w in enumerate(wraps):
            if w == "useMetadata":
                wraps[k] = meta_wrap[k] if meta_wrap else "black"
        bi[BI_WRAP_S], bi[BI_WRAP_T] = WRAPS[wraps[0]], WRAPS[wraps[1]]
        b = self._add(bi, bf, f"{mpath}.{input_name}")
        mean = self.mean(b)
        if kind == "albedo":
            self._check_albedo(b, where, ctx)
        elif kind == "emission":
            self._check_emission(b, where, ctx)
        return Channel(mean, b, st_name, st_value)

    def _st(self, inp, usd: bool, where: str, ctx):
        """(primvar name or None, constant st (2,), affine map (6,)) feeding a texture."""
        mpath, prim, warn = ctx
        src = _source(inp) if inp else None
        if src is None or src[0] == "value":
            if not usd:   # MaterialX: the default texture coordinates are the "st" primvar
                return "st", (0.0, 0.0), IDENTITY
            v = src[1] if src else (inp.Get() if inp else None)
            val = tuple(float(x) for x in _vec(v, 2, (0.0, 0.0)))
            warn.once("no-st", prim, f"{where} has no st connection (no UsdPrimvarReader_float2); "
                      f"the texture is read at st = {_fmt(val)} everywhere")
            return None, val, IDENTITY
        _, node, _ = src
        nid = node.GetIdAttr().Get() or ""
        if nid == "UsdTransform2d" or nid.startswith("ND_UsdTransform2d"):
            name, val, inner = self._st(node.GetInput("in"), True, where, ctx)
            sx, sy = _vec(_value(node, "scale"), 2, (1.0, 1.0))
            tx, ty = _vec(_value(node, "translation"), 2, (0.0, 0.0))
            rot = float(_vec(_value(node, "rotation", 0.0), 1, (0.0,))[0])
            for key, v in (("scale", (sx, sy)), ("translation", (tx, ty)), ("rotation", (rot,))):
                if not np.all(np.isfinite(v)):   # as NaN st values are: refused, not black
                    raise UsdradError(f"{node.GetPath()}: UsdTransform2d inputs:{key} "
                                      f"{_fmt(v)} is not finite ({where})", file=warn.path,
                                      prim=prim)
            r = math.radians(rot)
            c, s = math.cos(r), math.sin(r)
            outer = (c * sx, -s * sy, tx, s * sx, c * sy, ty)
            return name, val, _compose(outer, inner)
        if nid.startswith(("UsdPrimvarReader_float2", "ND_UsdPrimvarReader_vector2",
                           "ND_geompropvalue_vector2")):
            usd_reader = "UsdPrimvarReader" in nid
            var = str(_value(node, "varname" if usd_reader else "geomprop", "") or "")
            fb = tuple(float(x) for x in _vec(_value(
                node, "fallback" if usd_reader else "default"), 2, (0.0, 0.0)))
            if not var:
                warn.once("no-varname", prim, f"{where}: {node.GetPath()} names no primvar "
                          f"(varname); the texture is read at its fallback st {_fmt(fb)}")
                return None, fb, IDENTITY
            return var, fb, IDENTITY
        if nid.startswith("ND_texcoord_vector2"):
            index = int(_value(node, "index", 0) or 0)
            return ("st" if index == 0 else f"st{index}"), (0.0, 0.0), IDENTITY
        warn.once(f"node:{nid}", prim, f"{where}: st comes from {node.GetPath()} "
                  f"({nid or 'no id'}), which usdrad does not evaluate; the texture is read at "
                  "st = (0, 0) everywhere")
        return None, (0.0, 0.0), IDENTITY

    def _image(self, resolved: str, colorspace: str, kind: str, where: str, ctx, fallback):
        """(image index or -1, the file's wrap metadata) of a resolved file, read once."""
        mpath, prim, warn = ctx
        key = (resolved, colorspace)
        again = None      # an image released after its product was made, read again
        if key in self._image_at:
            idx = self._image_at[key][0]
            if idx < 0 or self.images[idx] is not None:
                return self._image_at[key]
            again = idx
        img, why = read_image(resolved)
        if img is None:
            then = "" if fallback is None else f"; using the texture's fallback {_fmt(fallback)}"
            warn.once(f"unreadable:{resolved}", prim, f"{where}: texture file {resolved}: "
                      f"{why}{then}")
            self._image_at[key] = (-1, None)
            return self._image_at[key]
        pix, _ = linearize(img, colorspace)
        if pix.shape[0] * pix.shape[1] > MAX_LOADED:
            h0, w0 = pix.shape[:2]
            pix = next(lv for lv in mip_pyramid(pix) if lv.shape[0] * lv.shape[1] <= MAX_LOADED)
            warn.once("downsampled", prim, f"{where}: texture file {resolved} is {w0} x {h0}; "
                      f"usdrad reads it box-filtered to {pix.shape[1]} x {pix.shape[0]}")
        bad = ~np.isfinite(pix)
        if np.any(bad):
            warn.once(f"nan-texels:{resolved}", prim, f"{where}: texture file {resolved} has "
                      f"{int(np.any(bad, axis=2).sum())} NaN or infinite texels; read as 0")
            pix = np.where(bad, 0.0, pix).astype(np.float32)
        if again is not None:
            self.images[again] = pix
            return self._image_at[key]
        self.images.append(pix)
        self.files.append(resolved)
        self._image_at[key] = (len(self.images) - 1, img.wrap)
        return self._image_at[key]

    def _raw_values(self, b: int, level_pixels: np.ndarray) -> np.ndarray:
        """The binding's output (before gain and clamp) at given texels (n, 4): (n, 3)."""
        bi, bf = self.bind_i[b], self.bind_f[b]
        ch = int(bi[BI_CHANNEL])
        if ch == 0:
            return level_pixels[:, :3] * bf[BF_SCALE:BF_SCALE + 3] + bf[BF_BIAS:BF_BIAS + 3]
        v = level_pixels[:, ch - 1] * bf[BF_SCALE + ch - 1] + bf[BF_BIAS + ch - 1]
        return np.repeat(v[:, None], 3, axis=1)

    def mean(self, b: int) -> np.ndarray:
        """Mean output of binding ``b`` over its image(s) (clamped, with gain): (3,)."""
        bi, bf = self.bind_i[b], self.bind_f[b]
        ids = [i for _, i in self.udim[bi[BI_UDIM_FIRST]:bi[BI_UDIM_FIRST] + bi[BI_UDIM_COUNT]]] \
            if bi[BI_UDIM_COUNT] else ([int(bi[BI_IMAGE])] if bi[BI_IMAGE] >= 0 else [])
        if not ids:
            fb = bf[BF_FALLBACK:BF_FALLBACK + 4][None]
            ch = int(bi[BI_CHANNEL])
            v = fb[:, :3] if ch == 0 else np.repeat(fb[:, ch - 1:ch], 3, axis=1)
            return np.clip(v[0] * bf[BF_GAIN:BF_GAIN + 3], bf[BF_LO], bf[BF_HI])
        # the same rows over the same images (one texture under several materials): once
        key = (tuple(ids), bi.tobytes(), bf.tobytes())
        if key not in self._means:
            vals = np.concatenate([np.clip(self._raw_values(b, self.images[i].reshape(-1, 4))
                                           * bf[BF_GAIN:BF_GAIN + 3], bf[BF_LO], bf[BF_HI])
                                   for i in ids])
            self._means[key] = vals.mean(axis=0)
        return self._means[key].copy()

    def _binding_texels(self, b: int) -> tuple[np.ndarray | None, np.ndarray]:
        """Every texel binding ``b`` reads, through its channel, scale and bias: (n, 3), or
        None without an image; and the binding's float row (its gain)."""
        bi, bf = self.bind_i[b], self.bind_f[b]
        if bi[BI_IMAGE] < 0:
            return None, bf
        ids = [i for _, i in self.udim[bi[BI_UDIM_FIRST]:bi[BI_UDIM_FIRST] + bi[BI_UDIM_COUNT]]] \
            if bi[BI_UDIM_COUNT] else [bi[BI_IMAGE]]
        return np.concatenate([self._raw_values(b, self.images[i].reshape(-1, 4))
                               for i in ids]), bf

    def _check_albedo(self, b: int, where: str, ctx) -> None:
        """Texel albedo outside [0, ALBEDO_CLAMP]: clamped, with one warning."""
        mpath, prim, warn = ctx
        v, bf = self._binding_texels(b)
        if v is None:
            return
        v = v * bf[BF_GAIN:BF_GAIN + 3]
        high = float(np.mean(np.any(v > ALBEDO_CLAMP, axis=1)))
        low = float(np.mean(np.any(v < 0, axis=1)))
        if high > 0:
            warn.once("albedo-clamp", prim, f"{where}: {100 * high:.3g} % of texels give "
                      f"albedo above {ALBEDO_CLAMP} (up to {float(v.max()):.4g}); clamped to "
                      f"{ALBEDO_CLAMP} (rho >= 1 never converges)")
        if low > 0:
            warn.once("albedo-negative", prim, f"{where}: {100 * low:.3g} % of texels "
                      "give a negative albedo; clamped to 0")

    def _check_emission(self, b: int, where: str, ctx) -> None:
        """Texels of negative emission: clamped to 0, with one warning (a texture that is
        negative everywhere emits nothing, and the stage may be left without emitters)."""
        _, prim, warn = ctx
        v, bf = self._binding_texels(b)
        if v is None:
            return
        low = float(np.mean(np.any(v * bf[BF_GAIN:BF_GAIN + 3] < 0, axis=1)))
        if low > 0:
            warn.once("emission-negative", prim, f"{where}: {100 * low:.3g} % of texels give "
                      "a negative emission; clamped to 0")

    def table(self) -> TextureTable | None:
        """Every image and binding collected, or None when no material reads a texture."""
        if not self.bind_i:
            return None
        bind_i = np.array(self.bind_i)
        udim = np.array(self.udim, np.int64).reshape(-1, 2)
        # only the images a binding reads (a base colour x (1 - metallic) product replaces
        # both of its factors)
        used = sorted(set(bind_i[bind_i[:, BI_IMAGE] >= 0, BI_IMAGE].tolist())
                      | set(udim[:, 1].tolist()))
        remap = np.full(len(self.images) + 1, -1, np.int64)
        remap[used] = np.arange(len(used))
        bind_i[:, BI_IMAGE] = np.where(bind_i[:, BI_IMAGE] >= 0, remap[bind_i[:, BI_IMAGE]],
                                       bind_i[:, BI_IMAGE])
        udim[:, 1] = remap[udim[:, 1]]
        images = [self.images[i] for i in used]
        # memory: the table is the images' only holder from here on; build_table lets each
        # decoded image go once its levels are copied (the shading is spent afterwards)
        self.images = [None] * len(self.images)
        return build_table(images, [self.files[i] for i in used],
                           bind_i, np.array(self.bind_f), udim, self.names)


def _authoring_layer(attr):
    """The layer whose opinion gives ``attr`` its value (asset paths anchor there)."""
    for spec in attr.GetPropertyStack():
        if spec.HasDefaultValue():
            return spec.layer
    return None


def _mtlx_reference(prim) -> str | None:
    """The .mtlx file a prim (or an ancestor) references, if any."""
    while prim and prim.GetPath() != Sdf.Path.absoluteRootPath:
        refs = prim.GetMetadata("references")
        if refs is not None:
            for r in list(refs.GetAddedOrExplicitItems()):
                if str(r.assetPath).lower().endswith(".mtlx"):
                    return str(r.assetPath)
        prim = prim.GetParent()
    return None


# ---------------------------------------------------------------------- texture coordinates

#: Primvar types read as st: two components; three-component ones give their first two.
_ST2 = ("texCoord2f[]", "texCoord2d[]", "texCoord2h[]", "float2[]", "double2[]", "half2[]")
_ST3 = ("texCoord3f[]", "texCoord3d[]", "texCoord3h[]", "float3[]", "double3[]", "half3[]")


def face_vertex_st(mesh, name: str, fallback, indices: np.ndarray, counts: np.ndarray, time,
                   warn: Warnings, where: str) -> np.ndarray:
    """The ``name`` primvar at every face-vertex of a mesh: (K, 2) float64.

    A missing primvar, one of the wrong type or of a length that fits no interpolation gives
    the reader's ``fallback`` everywhere, with a warning naming the prim and material."""
    k = int(indices.size)
    out = np.tile(np.asarray(fallback, np.float64), (k, 1))
    pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(name)
    if not pv or not pv.HasAuthoredValue():
        warn.once(f"no-st:{name}", str(mesh.GetPath()), f"{where} reads texture coordinates from "
                  f"primvar {name!r}, which the mesh lacks; using the reader's fallback "
                  f"{_fmt(fallback)}")
        return out
    tname = str(pv.GetTypeName())
    if tname not in _ST2 + _ST3:
        warn.once(f"st-type:{name}", str(mesh.GetPath()), f"{where}: primvar {name!r} is {tname}, "
                  f"not a float2 (texCoord2f[]); using the reader's fallback {_fmt(fallback)}")
        return out
    if tname in _ST3:
        warn.once(f"st-type:{name}", str(mesh.GetPath()), f"{where}: primvar {name!r} is {tname}; "
                  "reading its first two components as st")
    val = pv.ComputeFlattened(time)
    a = np.array(val if val is not None else [], np.float64).reshape(-1, 3 if tname in _ST3 else 2)
    a = a[:, :2]
    interp = pv.GetInterpolation()
    npts = int(indices.max(initial=-1)) + 1
    if interp == UsdGeom.Tokens.constant and len(a) >= 1:
        return np.tile(a[0], (k, 1))
    if interp == UsdGeom.Tokens.faceVarying and len(a) == k:
        res = a
    elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(a) >= npts:
        res = a[indices]
    elif interp == UsdGeom.Tokens.uniform and len(a) == len(counts):
        res = np.repeat(a, counts, axis=0)
    else:
        warn.once(f"st-length:{name}", str(mesh.GetPath()), f"{where}: primvar {name!r} has "
                  f"{len(a)} values, which does not fit {interp} interpolation ({len(counts)} "
                  f"faces, {k} face-vertices); using the reader's fallback {_fmt(fallback)}")
        return out
    if not np.all(np.isfinite(res)):
        raise UsdradError(f"primvar {name!r} holds NaN or infinite texture coordinates "
                          f"({where})", file=warn.path, prim=str(mesh.GetPath()))
    return res
