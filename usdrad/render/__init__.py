"""Pictures of a bake: pyvista off-screen rasterisation, exact per-pixel field, tone mapping.

Four modules, one per concern: display meshes (:mod:`~usdrad.render.display`),
rasterisation (:mod:`~usdrad.render.raster`), tone mapping
(:mod:`~usdrad.render.tonemapping`) and pictures written to files
(:mod:`~usdrad.render.pictures`); the names below are the API (``from usdrad import render``).

How a picture is made:

1. Every face of the baked meshes is fanned into triangles and drawn by pyvista (VTK,
   off-screen, no lighting, no anti-aliasing) from the camera with a flat colour that
   encodes the triangle's number: visibility and coverage, exact integers per pixel.
2. The pixel's barycentric coordinates in that triangle come from the camera ray through the
   pixel's centre, intersected with the triangle's plane in double precision (a colour pass
   with red/green/blue corners would quantise them to 1/255 of the triangle).
3. So each pixel knows its face and its reference coordinates (s, t) in that face (the
   face's own corners found geometrically, T-junction points placed on their edges), and the
   field is evaluated there *as the basis defines it*: one value per face for ``uniform``,
   bilinear (quads) or linear (triangles) in the corner values for ``vertex`` /
   ``faceVarying``, and the basis' own evaluation for in-memory fields (higher orders).
   No display subdivision is needed: every pixel is an exact evaluation.
4. The linear image is radiance ``L = B / pi`` (the radiosity primvar divided by pi). The
   EXR keeps it as float32; the PNG is tone-mapped: exposure (auto: the log-average
   luminance of the lit pixels maps to 0.18, an image of little contrast is brightened
   until its brightest pixel is white; times ``2**exposure``), then either a hard clip at 1
   (``clip``, the default) or Reinhard's ``L / (1 + L)`` on luminance (``reinhard``), then
   the sRGB transfer function (IEC 61966-2-1).
"""

from .display import (
    DisplayMesh,
    Frames,
    coarsened,
    face_frames,
    fan,
    from_field,
    from_layer,
    textured_from_layer,
)
from .pictures import (
    Picture,
    comparison,
    default_outputs,
    picture,
    read_image,
    render_files,
    write_image,
)
from .raster import (
    Image,
    Raster,
    barycentrics,
    face_normals,
    fit_clipping,
    pixel_rays,
    rasterize,
    render_mesh,
    seen_from_behind,
    shade,
)
from .tonemapping import (
    FLAT_GREY,
    FLAT_STRIPE,
    KEY,
    LIT_FRACTION,
    MAX_EXPOSURE,
    TONEMAPS,
    auto_exposure,
    edge_mask,
    mark_flat,
    overlay_edges,
    srgb_encode,
    tonemap,
)

__all__ = ["FLAT_GREY", "FLAT_STRIPE", "KEY", "LIT_FRACTION", "MAX_EXPOSURE", "TONEMAPS",
           "DisplayMesh", "Frames", "Image", "Picture", "Raster", "auto_exposure",
           "barycentrics", "coarsened", "comparison", "default_outputs", "edge_mask",
           "face_frames", "face_normals", "fan", "fit_clipping", "from_field", "from_layer",
           "mark_flat", "overlay_edges", "picture", "pixel_rays", "rasterize", "read_image",
           "render_files", "render_mesh", "seen_from_behind", "shade", "srgb_encode",
           "textured_from_layer", "tonemap", "write_image"]
