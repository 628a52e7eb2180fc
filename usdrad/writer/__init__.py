"""Writing a bake (one of the three USD rooms, with :mod:`usdrad.usd` and
:mod:`usdrad.bakelayer`): the delta layer (:mod:`~usdrad.writer.layer`), primvars resampled
onto its topology (:mod:`~usdrad.writer.resample`), its validation
(:mod:`~usdrad.writer.validate`), the preview variant (:mod:`~usdrad.writer.preview`,
:mod:`~usdrad.writer.textured_preview`) and the wrapper stage that shows it
(:mod:`~usdrad.writer.wrapper`)."""
