"""Every pxr import of usdrad lives in this package: reading stages (:mod:`~usdrad.usd.read`),
writing bake layers (:mod:`~usdrad.usd.write`, :mod:`~usdrad.usd.validate`,
:mod:`~usdrad.usd.preview`), reading bakes back (:mod:`~usdrad.usd.bakelayer`) and the
RadiosityAPI schema (:mod:`~usdrad.usd.schema`)."""
