"""usdrad: a USD-native Monte Carlo radiosity baker.

``usdrad.bake(stage)`` reads a stage, meshes every surface as a quadtree in its (u,v)
domain, estimates radiosity by path tracing with Embree, projects it onto a basis by
integrating against the duals, and writes a delta layer of ``primvars:radiosity``.
"""

from .bake import BakeResult, bake
from .errors import UsdradError
from .settings import BakeSettings
from .version import VERSION as __version__

__all__ = ["BakeResult", "BakeSettings", "UsdradError", "__version__", "bake"]
