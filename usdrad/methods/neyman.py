"""``--allocation neyman`` (the default of path-traced constant bakes): samples where the
relative error per sample is high, after a pilot.

The error a bake is judged by is relative, cell by cell: the RMS over elements of
``s_i / mu_i``. With ``r_i = sigma_i / mu_i`` the relative spread of one sample of element
i, ``n_i`` its samples and equal cost per sample, ``sum_i r_i^2 / n_i`` under ``sum_i n_i = N``
is least at ``n_i ~ r_i`` (Lagrange; Neyman's allocation over strata). The ``r_i`` are not
known beforehand, so a bake of ``N_i`` samples per element spends

1. a **pilot** of ``p_i = N_i // PILOT_DIVISOR`` samples per element (its own streams), which
   measures ``r_i``, then
2. a **main pass** of the rest, ``sum_i m_i = sum_i (N_i - p_i)``, shared by ``r_i`` between a
   floor ``(N_i - p_i) // FLOOR_DIVISOR`` and a cap ``CAP (N_i - p_i)`` per element, so
   the bake's total of samples is exactly what was asked.

An element the pilot finds unlit (zero within its standard error: nothing reached it, or one
path did) has no relative error to measure; it keeps its even share ``N_i - p_i``, so dark
corners neither swallow the budget nor starve (dim is not black).

**No bias.** The final value is ``w_i P_i + (1 - w_i) M_i`` with ``P_i`` the pilot's mean,
``M_i`` the main pass's and ``w_i = p_i / N_i``, a weight fixed before anything is traced.
``P_i`` is unbiased; ``M_i`` is an unbiased mean for every count ``m_i >= 1`` (its samples are
stratified over the element from streams independent of the pilot's), so it is unbiased
given the allocation, hence unconditionally, though ``m_i`` depends on the pilot. Pooling by
the realised counts (``p_i / (p_i + m_i)``) would not be: a pilot that came out low gives a
large ``r_i``, so more main samples and less weight to that low pilot (a bias of order
``1 / p_i``). The fixed weight costs little: with ``f = 1 / PILOT_DIVISOR`` the mean relative
variance is ``f <r^2> + (1 - f) <r>^2`` (over ``N``) against ``<r^2>`` for the even split and
``<r>^2 / (1 - f)`` if the pilot were thrown away.

Costs per sample are taken as equal (the kernels do not report rays per path per element).
Budgets below ``MIN_SAMPLES`` per element keep the even split (a pilot of a few samples
measures nothing). Face clusters of two or more faces keep their budgets as clusters
(:func:`usdrad.methods.pathtrace.cluster_allocation`), shared between them by a pilot of
their own (``CLUSTER_PILOT_DIVISOR``; :func:`usdrad.mesh.clusters.main_counts`, ``n ~
r^(2/3)`` above a floor, the pilot thrown away; where every element asks at least
``MIN_SAMPLES``); single elements beside them are allocated here.
"""

from __future__ import annotations

import numpy as np

from .. import bases, mesh
from ..bases import ElementField
from ..color import LUMA
from ..mesh.clusters import lit_values, sizes
from ..sampling import combine

#: The pilot takes ``1 / PILOT_DIVISOR`` of each element's samples.
PILOT_DIVISOR = 8
#: No element's main pass gets fewer than ``1 / FLOOR_DIVISOR`` of its even share.
FLOOR_DIVISOR = 4
#: ... nor more than ``CAP`` times it.
CAP = 4
#: Face clusters of two or more faces: their own pilot takes ``1 / CLUSTER_PILOT_DIVISOR``
#: of each one's budget and the rest is shared by its relative errors
#: (:func:`usdrad.methods.pathtrace.cluster_allocation`; that pilot is used for nothing
#: else, so unbiased).
CLUSTER_PILOT_DIVISOR = 8
#: Elements asking fewer samples than this keep them all in one pass.
MIN_SAMPLES = 32

#: Paths per chunk of the pilot (an eighth of the main pass's: a short pass that fills
#: the threads; a constant, so the chunking, which the bits do not depend on anyway, does
#: not follow the thread count).
PILOT_CHUNK_PATHS = 1 << 12

#: Seed salt of the pilot (its streams are independent of the main pass's).
_PILOT_SALT = np.uint64(0x4E_E7_3A_11)


def pilot_seed(seed: int) -> int:
    """The seed of the Neyman pilot of a bake seeded ``seed``."""
    return int(combine(np.uint64(seed), _PILOT_SALT))


def eligible(el: mesh.Elements, samples: np.ndarray) -> np.ndarray:
    """Elements this allocation shares samples between: (E,) bool (at least ``MIN_SAMPLES``,
    not a face of a multi-face cluster)."""
    ok = samples >= MIN_SAMPLES
    if el.cluster is not None and len(el):
        cid = mesh.clusters.compact(el.cluster)
        ok &= sizes(cid)[cid] == 1
    return ok


def main_counts(even: np.ndarray, lum: np.ndarray, err: np.ndarray, pilot: np.ndarray
                ) -> np.ndarray:
    """Main-pass samples (k,) int64 summing exactly to ``even.sum()``.

    ``even`` (k,): each element's even share (its samples less the pilot); ``lum``, ``err``
    (k,): the pilot's luminance and its standard error from ``pilot`` (k,) samples. Lit
    elements get ``clip(lambda r_i sqrt(even_i), floor_i, cap_i)`` with ``lambda`` set so
    the total is met (``sqrt(even_i)``: where per-prim settings ask more samples of some
    elements, their ``r_i^2 / n_i`` weigh in proportion, ``sum even_i r_i^2 / n_i`` least;
    under one count it is Neyman's ``n_i ~ r_i``), in multiples of a quantum ``q``
    (:func:`quantum`: the path tracer runs each distinct count as its own chunks, so a few
    counts keep chunks full) rounded by largest remainders
    (ties to the lower index), the last ``< q`` samples to the largest element with room;
    unlit ones keep their even share.
    """
    even = np.asarray(even, np.int64)
    out = even.copy()
    lit = lit_values(lum, err) & np.isfinite(err)
    if not np.any(lit):
        return out
    # relative spread per sample, weighted by sqrt of the share asked (per-prim samples)
    r = err[lit] * np.sqrt(pilot[lit]) / lum[lit] * np.sqrt(even[lit] / even[lit].mean())
    lo = np.maximum(1, even[lit] // FLOOR_DIVISOR)
    hi = CAP * even[lit]
    total = int(even[lit].sum())
    if total <= int(lo.sum()) or not np.any(r > 0):
        return out
    # sum(clip(lam r, lo, hi)) is continuous and non-decreasing in lam: bisect in log space
    pos = r > 0
    a = float(np.min(lo[pos] / r[pos])) * 0.5
    b = float(np.max(hi[pos] / r[pos])) * 2.0
    for _ in range(200):
        mid = np.sqrt(a * b)
        if np.clip(mid * r, lo, hi).sum() < total:
            a = mid
        else:
            b = mid
        if b <= a * (1 + 1e-15):
            break
    x = np.clip(b * r, lo, hi)
    q = quantum(even[lit])
    lo_q, hi_q = -(-lo // q), hi // q
    xq = np.clip(x / q, lo_q, hi_q)
    n = np.clip(np.floor(xq).astype(np.int64), lo_q, hi_q)
    units = total // q
    left = units - int(n.sum())
    if left > 0:
        frac = np.where(n < hi_q, xq - n, -np.inf)
        n[np.argsort(-frac, kind="stable")[:left]] += 1
    elif left < 0:
        frac = np.where(n > lo_q, xq - n, np.inf)
        n[np.argsort(frac, kind="stable")[:-left]] -= 1
    n = n * q
    rest = total - int(n.sum())
    if rest > 0:
        room = np.flatnonzero(n + rest <= hi)
        if room.size:
            n[room[np.argmax(n[room])]] += rest
        else:   # q large against some shares: one sample each where there is room
            n[np.flatnonzero(n < hi)[:rest]] += 1
    out[lit] = n
    return out


#: The main pass's counts are multiples of the median even share over this.
QUANTA = 16


def quantum(even: np.ndarray) -> int:
    """The step of the main pass's counts (``even`` (k,) the even shares)."""
    return max(1, int(np.median(even)) // QUANTA)


def mix_fields(fld: bases.Field, pilot: bases.Field, rows: np.ndarray, w: np.ndarray) -> None:
    """``w P + (1 - w) M`` in ``fld``'s ``rows`` (ElementFields of the constant basis), its
    stderr as of independent estimates, and the same for each ``extra`` primvar the pilot
    also has (``:stderr`` ones in quadrature): the relation of radiosity, irradiance and
    per-light parts stays linear."""
    wv = w[:, None]

    def mean(a, b):
        return wv * a + (1 - wv) * b

    def err(a, b):
        return np.sqrt((wv * a) ** 2 + ((1 - wv) * b) ** 2)

    fld.values[rows] = mean(pilot.values, fld.values[rows])
    fld.stderr[rows] = err(pilot.stderr, fld.stderr[rows])
    for key, (v, interp) in list(fld.extra.items()):
        if key not in pilot.extra:
            continue
        v = np.array(v, dtype=np.float64, copy=True)
        pv = np.asarray(pilot.extra[key][0], np.float64)
        v[rows] = (err if key.endswith(":stderr") else mean)(pv, v[rows])
        fld.extra[key] = (v, interp)


def estimate(run, engine, el: mesh.Elements, samples, seed: int, bar=None, executor=None):
    """A constant-basis bake of ``samples`` (one or (E,)) per element allocated by a pilot.

    ``run(sub, counts, seed[, chunk_paths, cluster_pilot_divisor]) -> Field`` path-traces
    elements ``sub`` with ``counts`` (k,) samples each (the caller's
    :func:`~usdrad.methods.pathtrace.sampled_field` with its executor and progress bar).
    Returns the field, ``info`` recording the allocation, and the per-element counts
    ``pilot + main`` (E,) int64 (their sum is the budget's; a multi-face cluster's faces keep
    their nominal counts, the cluster's own pilot and main pass sum to its budget).
    None where nothing is allocated here (no element eligible, no cluster pilot).
    """
    per_el = np.broadcast_to(np.asarray(samples, dtype=np.int64), (len(el),)).copy()
    rows = np.flatnonzero(eligible(el, per_el))
    multi = (el.cluster is not None and len(el) > 0 and per_el.min() >= MIN_SAMPLES
             and bool(np.any(sizes(mesh.clusters.compact(el.cluster)) > 1)))
    # None: the clusters' own default (clusters.PILOT_DIVISOR)
    divisor = CLUSTER_PILOT_DIVISOR if multi else None
    if rows.size == 0 and not multi:
        return None
    if rows.size == 0:
        fld = run(el, per_el, seed, None, divisor)
        fld.info = dict(fld.info, allocation="neyman", neymanPilot=0)
        return fld, per_el
    p = np.maximum(1, per_el[rows] // PILOT_DIVISOR)
    sub = mesh.Elements(el.patch[rows], el.level[rows], el.code[rows], el.uvi[rows], None)
    pf = run(sub, p, pilot_seed(seed), PILOT_CHUNK_PATHS)
    even = per_el[rows] - p
    m = main_counts(even, pf.values @ LUMA, pf.stderr @ LUMA, p)
    counts = per_el.copy()
    counts[rows] = m
    fld = run(el, counts, seed, None, divisor)
    assert isinstance(fld, ElementField)
    mix_fields(fld, pf, rows, p / per_el[rows])
    counts[rows] += p
    fld.info = dict(fld.info, allocation="neyman", neymanPilot=int(p.sum()),
                    samplesMin=int(counts[rows].min()), samplesMax=int(counts[rows].max()))
    return fld, counts
