"""usdrad: a USD-native Monte Carlo radiosity baker.

``usdrad.bake(stage)`` reads a stage, meshes every surface as a quadtree in its (u,v)
domain, estimates radiosity by path tracing with Embree, projects it onto a basis by
integrating against the duals, and writes a delta layer of ``primvars:radiosity``.
"""

__version__ = "0.1.0"

from .errors import UsdradError  # noqa: E402


def bake(*args, **kwargs):
    """See :func:`usdrad.baker.bake`."""
    from .baker import bake as _bake

    return _bake(*args, **kwargs)


__all__ = ["UsdradError", "__version__", "bake"]
