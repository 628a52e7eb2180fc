"""Meshes in each patch's (u,v) domain: quadtrees (:mod:`~usdrad.mesh.quadtree`), their map
to 3D (:mod:`~usdrad.mesh.geometry`), welded vertices and hanging nodes
(:mod:`~usdrad.mesh.topology`), and from a ray hit back to an element
(:mod:`~usdrad.mesh.lookup`); faces below the element size grouped into clusters
(:mod:`~usdrad.mesh.clusters`)."""

from . import clusters
from .geometry import (
                       Points,
                       areas,
                       centroids,
                       corner_count,
                       corner_reference,
                       curved_map,
                       element_uv,
                       evaluate,
                       patch_map,
                       planar_patches,
                       quadrature,
                       reference_area,
                       reference_samples,
                       surface_map,
)
from .quadtree import MAX_LEVEL, RES, Elements, children, refine, roots, uniform
from .topology import VertexTable, balance, vertex_keys, vertex_points, vertices

__all__ = ["MAX_LEVEL", "clusters", "RES", "Elements", "Points", "VertexTable", "areas", "balance",
           "centroids", "children", "corner_count", "corner_reference", "curved_map", "element_uv",
           "evaluate", "patch_map", "planar_patches", "quadrature", "reference_area",
           "reference_samples", "refine", "roots", "surface_map", "uniform", "vertex_keys",
           "vertex_points",
           "vertices"]
