"""Element means estimated in rounds: pooling, fixed-weight mixing, and sampling to a noise
target (``--target-error``).

An :class:`ElementEstimate` is one value per element (the constant basis' field) with its
standard error and the samples behind it. Rounds of path tracing on the elements still above
the target are pooled into it (:meth:`ElementEstimate.pool`); estimates of two methods are
mixed per element with weights fixed before either was computed (:func:`mix`), so mixing adds
no bias. The target is a relative standard error of the luminance of each element's mean.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import bases, mesh
from ..bases import ElementField
from ..color import LUMA
from ..errors import UsdradError
from ..sampling import combine
from ..trace import Engine
from .pathtrace import sampled_field

#: Salt of the seeds of successive rounds (round r traces with ``combine(seed, salt + r)``).
ROUND_SALT = 0x70A5

#: A round asks for this much more than the error model says it needs (the model's errors
#: are themselves estimates): fewer rounds, little waste.
OVERSHOOT = 1.15

#: Most a round may multiply an element's samples by.
MAX_GROWTH = 4

#: Fewest samples a top-up round gives an element (smaller rounds cost more than they save).
MIN_ROUND_SAMPLES = 8


def round_seed(seed: int, r: int) -> int:
    """The seed of round ``r`` of a bake seeded ``seed``."""
    return int(combine(np.uint64(seed), np.uint64(ROUND_SALT + r)))


@dataclass
class ElementEstimate:
    """Element means of B and what is known about their noise.

    Attributes
    ----------
    mean, stderr : (E, 3)
    n : (E,) float64
        Samples behind each mean (path samples; 0 where none).
    """

    mean: np.ndarray
    stderr: np.ndarray
    n: np.ndarray

    @classmethod
    def empty(cls, e: int) -> ElementEstimate:
        return cls(np.zeros((e, 3)), np.full((e, 3), np.inf), np.zeros(e))

    @classmethod
    def of(cls, f: ElementField, n) -> ElementEstimate:
        return cls(f.values.copy(), f.stderr.copy(),
                   np.broadcast_to(np.asarray(n, float), (f.values.shape[0],)).copy())

    def relative_error(self) -> np.ndarray:
        """Relative standard error of each mean's luminance: (E,); 0 where the mean and its
        error are both 0 (a surface that is certainly dark), inf where nothing is known."""
        lum, err = self.mean @ LUMA, self.stderr @ LUMA
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(lum > 0, err / lum, np.where(err > 0, np.inf, 0.0))
        return np.where(np.isfinite(err), rel, np.inf)

    def pool(self, rows: np.ndarray, other: ElementEstimate) -> None:
        """Pool samples of the same estimator (path tracing) into ``rows``: the count-weighted
        mean, and the variance of all samples together (within-round spread plus the spread
        of the round means)."""
        n1, n2 = self.n[rows, None], other.n[:, None]
        n = n1 + n2
        m1, m2 = self.mean[rows], other.mean
        mean = (n1 * m1 + n2 * m2) / n
        v1 = np.where(np.isfinite(self.stderr[rows]), self.stderr[rows] ** 2 * n1, 0.0)
        v2 = np.where(np.isfinite(other.stderr), other.stderr**2 * n2, 0.0)
        ss = ((n1 - 1).clip(0) * v1 + (n2 - 1).clip(0) * v2
              + n1 * (m1 - mean) ** 2 + n2 * (m2 - mean) ** 2)
        var = ss / np.maximum(n - 1, 1)
        self.mean[rows] = mean
        self.stderr[rows] = np.where(n > 1, np.sqrt(var / n), np.inf)
        self.n[rows] = n[:, 0]


def mix(a: ElementEstimate, b: ElementEstimate, wa: np.ndarray) -> ElementEstimate:
    """``wa a + (1 - wa) b`` per element with weights ``wa`` (E,) fixed beforehand (so the
    mix is unbiased when both are); errors combined as independent."""
    w = wa[:, None]
    sa = np.where(np.isfinite(a.stderr), a.stderr, 0.0)
    sb = np.where(np.isfinite(b.stderr), b.stderr, 0.0)
    err = np.sqrt((w * sa) ** 2 + ((1 - w) * sb) ** 2)
    err = np.where(((w > 0) & ~np.isfinite(a.stderr)) | ((w < 1) & ~np.isfinite(b.stderr)),
                   np.inf, err)
    return ElementEstimate(w * a.mean + (1 - w) * b.mean, err, a.n + b.n)


@dataclass
class Budget:
    """When rounds stop: the target, a wall-clock limit and a cap on samples per element.

    Attributes
    ----------
    target : float or None
        Relative standard error to reach (luminance, per element).
    time_limit : float or None
        Seconds from ``start`` after which no new round begins.
    max_samples : int or None
        Most path samples one element may take (particles: this times the elements).
    """

    target: float | None = None
    time_limit: float | None = None
    max_samples: int | None = None
    start: float = field(default_factory=time.perf_counter)

    def left(self) -> float:
        if self.time_limit is None:
            return np.inf
        return self.time_limit - (time.perf_counter() - self.start)


def topup_counts(est: ElementEstimate, rows: np.ndarray, target: float,
                 max_samples: int | None, per_sample_var: np.ndarray | None = None) -> np.ndarray:
    """Further path samples each element of ``rows`` needs to reach ``target`` (0 where met
    or capped): from its own relative error and count, or ``per_sample_var`` (rows,) (the
    relative variance of one sample) where given."""
    rel = est.relative_error()[rows]
    n = est.n[rows]
    if per_sample_var is None:
        per_sample_var = np.where(np.isfinite(rel) & (n > 0), rel**2 * n, np.nan)
    need = np.where(np.isfinite(per_sample_var), per_sample_var / target**2 * OVERSHOOT - n,
                    np.maximum(n, MIN_ROUND_SAMPLES))
    need = np.where(rel > target, np.maximum(np.ceil(need), MIN_ROUND_SAMPLES), 0)
    if max_samples is not None:
        need = np.minimum(need, np.maximum(max_samples - n, 0))
    return need.astype(np.int64)


def pathtrace_rounds(engine: Engine, el: mesh.Elements, est: ElementEstimate, seed: int,
                     budget: Budget, first_round: int = 1, bar=None,
                     per_sample_var: np.ndarray | None = None) -> int:
    """Path-trace the elements above ``budget.target`` in rounds, pooled into ``est``, until
    all meet it, the time limit passes or every remaining one is at ``max_samples``.

    Each round sizes itself from the measured errors and, under a time limit, from the
    rate of the previous round. Returns the rounds traced.
    """
    if budget.target is None:
        return 0
    r = first_round
    rate = None
    while True:
        rows = np.flatnonzero(est.relative_error() > budget.target)
        if rows.size == 0:
            break
        need = topup_counts(est, rows, budget.target, budget.max_samples,
                            None if per_sample_var is None else per_sample_var[rows])
        keep = need > 0
        rows, need = rows[keep], need[keep]
        if rows.size == 0:
            break
        left = budget.left()
        if left <= 0:
            break
        # at most MAX_GROWTH times the samples so far: the rate of the round is measured
        # before a big one is asked for (and a wrong error model costs a round, not hours)
        need = np.minimum(need, np.maximum(MAX_GROWTH * est.n[rows], MIN_ROUND_SAMPLES)
                          ).astype(np.int64)
        if rate is not None and need.sum() > rate * left:   # the time left buys this much
            need = np.maximum((need * (rate * left / need.sum())).astype(np.int64), 1)
        t0 = time.perf_counter()
        f = sampled_field(engine, el.take(rows), None, bases.CONSTANT, need, round_seed(seed, r),
                          bar)
        rate = need.sum() / max(time.perf_counter() - t0, 1e-9)
        est.pool(rows, ElementEstimate.of(f, need))
        per_sample_var = None   # measured now: the elements' own errors take over
        r += 1
    return r - first_round


def pathtrace_to_target(engine: Engine, el: mesh.Elements, f: bases.Field, samples, seed: int,
                        basis: bases.Basis, budget: Budget, bar=None) -> bases.Field:
    """A path-traced field ``f`` of ``samples`` per element, topped up in rounds
    (:func:`pathtrace_rounds`) to ``budget.target``; element bases only."""
    if not basis.elementwise:
        raise UsdradError("--target-error with path tracing needs --basis constant or haar "
                          "(--method shoot takes every basis)")
    est = ElementEstimate.of(ElementField(f.values, f.stderr), samples)
    r = pathtrace_rounds(engine, el, est, seed, budget, bar=bar)
    out = basis.element_field(engine.scene, el, est.mean, est.stderr)
    out.info = dict(f.info, targetRounds=r) if r else dict(f.info)
    return out
