"""Triangulating big faces: the ear clipping usdrad used for every n-gon against what reads
them now (ring halving for convex faces, mapbox earcut for others).

    python benchmarks/polygons.py            # medians of 3 runs, with the load average

Ear clipping is O(n^2) to O(n^3) in pure Python; it is timed only up to 1,000 corners (a
4,000-corner circle took 221 s, at load average 5.7 on 2 cores shared). ``triangulate`` is
timed up to 100,000 corners. Measured (2 cores shared, load average 5.7, median of 3):

    corners  shape    ear clip s   now s
       1000  circle         8.84   0.019
       4000  circle       220.75   0.028
      20000  circle            -   0.357   (ring halving)
     100000  circle            -   1.062
     100000  wavy              -   5.833   (earcut; r = 1 + 0.3 sin 7t)
     100000  star              -  19.808   (earcut; 50,000 spikes: its worst case here)
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from usdrad.usd.polygons import ear_clip, triangulate

#: Ear clipping is timed up to this many corners (4,000 took 221 s at load average 5.7).
EAR_CLIP_UP_TO = 1000


def shapes(n):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    for name, r in (("circle", np.ones(n)), ("wavy", 1 + 0.3 * np.sin(7 * t)),
                    ("star", np.where(np.arange(n) % 2 == 0, 1.0, 0.6))):
        p = np.stack([r * np.cos(t), np.zeros(n), -r * np.sin(t)], 1).astype(np.float32)
        yield name, p.astype(np.float64)


def median_time(fn, runs=3):
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main():
    print(f"load average {os.getloadavg()}")
    print(f"{'corners':>8}  {'shape':<7}  {'ear clip s':>10}  {'now s':>8}  triangles")
    for n in (1000, 4000, 20000, 100000):
        for name, pw in shapes(n):
            now = median_time(lambda pw=pw: triangulate(pw))
            old = "-"
            if n <= EAR_CLIP_UP_TO and name == "circle":
                p2 = np.stack([pw[:, 0], -pw[:, 2]], 1)
                old = f"{median_time(lambda p2=p2: ear_clip(p2), runs=1):.2f}"
            print(f"{n:>8}  {name:<7}  {old:>10}  {now:>8.3f}  {len(triangulate(pw))}")


if __name__ == "__main__":
    main()
