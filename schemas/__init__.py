"""The RadiosityAPI schema (``schema.usda``, its ``generatedSchema.usda`` and the USD plugin's
``plugInfo.json``), installed as the package data ``usdrad.schemas``."""
