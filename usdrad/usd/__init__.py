"""Reading a USD stage into a :class:`~usdrad.scene.Scene` (:mod:`~usdrad.usd.read`): the
first of the three USD rooms (pxr is imported here, in :mod:`usdrad.writer`, which writes
bake layers, and in :mod:`usdrad.bakelayer`, which reads them back), with the RadiosityAPI
schema (:mod:`~usdrad.usd.schema`)."""
