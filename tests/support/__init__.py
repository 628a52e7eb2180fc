"""Test support: analytic references (:mod:`analytic`), stages written on the fly
(:mod:`stages`), numpy scenes (:mod:`scenes`) and the stability measurements
(:mod:`stability`, shared with ``benchmarks/stability.py``)."""
