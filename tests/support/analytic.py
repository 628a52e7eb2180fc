"""Exact answers the tests compare against: Howell's configuration factors, the one-element
box solution, Lambert's formula for polygonal emitters, and dual functions by their
definition."""

from __future__ import annotations

import numpy as np


def parallel_rectangles(a: float, b: float, c: float) -> float:
    """Configuration factor between directly opposed parallel a x b rectangles at distance c
    (Howell's catalogue, C-11)."""
    x, y = a / c, b / c
    x1, y1 = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return float(2.0 / (np.pi * x * y) * (
        np.log(x1 * y1 / np.sqrt(1 + x * x + y * y))
        + x * y1 * np.arctan(x / y1) + y * x1 * np.arctan(y / x1)
        - x * np.arctan(x) - y * np.arctan(y)))


def perpendicular_rectangles(l: float, w: float, h: float) -> float:
    """Configuration factor from a w x l rectangle to an h x l rectangle perpendicular to it,
    sharing the edge of length l (Howell's catalogue, C-14)."""
    ww, hh = w / l, h / l
    s = ww * ww + hh * hh
    a = (1 + ww * ww) * (1 + hh * hh) / (1 + s)
    b = (ww * ww * (1 + s) / ((1 + ww * ww) * s)) ** (ww * ww)
    c = (hh * hh * (1 + s) / ((1 + hh * hh) * s)) ** (hh * hh)
    return float(1.0 / (np.pi * ww) * (
        ww * np.arctan(1 / ww) + hh * np.arctan(1 / hh) - np.sqrt(s) * np.arctan(1 / np.sqrt(s))
        + 0.25 * np.log(a * b * c)))


def box_form_factors(dx: float, dy: float, dz: float) -> np.ndarray:
    """Face-to-face configuration factors inside an axis-aligned box: (6, 6).

    Faces in the order -x, +x, -y, +y, -z, +z; rows sum to one.
    """
    size = np.array([dx, dy, dz], float)
    f = np.zeros((6, 6))
    for i in range(6):
        ai = i // 2
        others = [k for k in range(3) if k != ai]
        for j in range(6):
            aj = j // 2
            if i == j:
                continue
            if ai == aj:
                f[i, j] = parallel_rectangles(size[others[0]], size[others[1]], size[ai])
            else:
                common = [k for k in range(3) if k not in (ai, aj)][0]
                f[i, j] = perpendicular_rectangles(size[common], size[aj], size[ai])
    return f


def box_solution(f: np.ndarray, albedo: np.ndarray, emission: np.ndarray) -> np.ndarray:
    """Exact one-element-per-face radiosity ``(I - rho F) B = E``: (6, 3) from (6, 3) inputs."""
    out = np.zeros_like(emission, dtype=float)
    for c in range(emission.shape[1]):
        out[:, c] = np.linalg.solve(np.eye(f.shape[0]) - albedo[:, c, None] * f, emission[:, c])
    return out


def lambert_irradiance(p, n, poly, radiance):
    """Irradiance at points ``p`` (m, 3), normals ``n`` (m, 3), from a uniform Lambertian
    polygon (k, 3) of ``radiance``: ``(L/2) |sum theta_i n . unit(v_i x v_{i+1})|``, after
    clipping the polygon to the half-space in front of each point."""
    out = np.zeros(len(p))
    for j in range(len(p)):
        v = clip_front(np.asarray(poly, float) - p[j], n[j])
        if len(v) < 3:
            continue
        s = 0.0
        for i in range(len(v)):
            a, b = v[i], v[(i + 1) % len(v)]
            c = np.cross(a, b)
            cn = np.linalg.norm(c)
            if cn == 0:
                continue
            theta = np.arctan2(cn, np.dot(a, b))
            s += theta * np.dot(n[j], c / cn)
        out[j] = 0.5 * radiance * abs(s)
    return out


def clip_front(v, n):
    """Clip polygon ``v`` (k, 3) (relative to the point) to ``dot(x, n) >= 0``."""
    out = []
    d = v @ n
    for i in range(len(v)):
        a, b = v[i], v[(i + 1) % len(v)]
        da, db = d[i], d[(i + 1) % len(v)]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            t = da / (da - db)
            out.append(a + t * (b - a))
    return np.array(out)


def duals(phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Dual functions at the same points: (q, k), with ``gram(duals, phi) = I`` for the
    Gram matrix ``G = (phi w)^T phi`` of functions ``phi`` (q, k) at points of weights ``w``."""
    return phi @ np.linalg.inv((phi * w[:, None]).T @ phi)
