"""Curved surfaces as (u,v) patches: subdivision surfaces (patch trees of exact bicubic
B-splines, :mod:`~usdrad.surface.tree`, built by :mod:`~usdrad.surface.catmark`'s rules),
their evaluation in numba and numpy (:mod:`~usdrad.surface.evaluate`)."""
