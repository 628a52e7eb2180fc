"""IES LM-63 photometric files (``shaping:ies:file``) as a regular grid of intensities.

Read: the keyword lines up to ``TILT=``, ``TILT=NONE`` or ``TILT=INCLUDE`` (its tilt table is
skipped: tilt factors scale by lamp tilt, which a baked light does not have), then the
numbers: lamps, lumens per lamp, candela multiplier, vertical and horizontal angle counts,
photometric type, units, three sizes, ballast factor, a reserved factor, watts, the vertical
angles, the horizontal angles and the candela values (one row of vertical values per
horizontal angle). Only type C photometry (type 1, vertical angle 0 at the nadir) is read.

Horizontal symmetry follows LM-63: one angle (rotationally symmetric), a last angle of 90
(quadrant symmetry), 180 (bilateral), 360 (none). The profile is resampled bilinearly onto
``GRID`` (vertical 0..180 degrees, horizontal 0..360 degrees, 1 degree steps); directions past
the file's last vertical angle get 0.
"""

from __future__ import annotations

import numpy as np

from ..errors import UsdradError

#: Grid of the resampled profile: vertical x horizontal samples (1 degree steps, both ends).
GRID = (181, 361)


def parse_ies(text: str, where: str, prim: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertical angles (nv,), horizontal angles (nh,), candela (nh, nv)) in degrees and
    candela (multiplier and ballast factor applied)."""
    lines = text.splitlines()
    k = next((i for i, ln in enumerate(lines) if ln.strip().upper().startswith("TILT")), None)
    if k is None:
        raise UsdradError(f"IES file {where!r} has no TILT= line (not LM-63)", prim=prim)
    tilt = lines[k].split("=", 1)[-1].strip().upper()
    try:
        nums = [float(t) for ln in lines[k + 1:] for t in ln.replace(",", " ").split()]
    except ValueError as exc:
        raise UsdradError(f"IES file {where!r}: not a number after TILT ({exc})",
                          prim=prim) from None
    if tilt == "INCLUDE":
        if len(nums) < 2:
            raise UsdradError(f"IES file {where!r}: its tilt table is cut short", prim=prim)
        n = int(nums[1])
        nums = nums[2 + 2 * n:]
    elif tilt != "NONE":
        raise UsdradError(f"IES file {where!r}: TILT={tilt} (a separate tilt file) is not read",
                          prim=prim)
    if len(nums) < 13:
        raise UsdradError(f"IES file {where!r} is cut short", prim=prim)
    mult, nv, nh, ptype = nums[2], int(nums[3]), int(nums[4]), int(nums[5])
    ballast = nums[10]
    body = nums[13:]
    if ptype != 1:
        raise UsdradError(f"IES file {where!r}: photometric type {ptype} (only type C, 1, is "
                          "read)", prim=prim)
    if nv < 1 or nh < 1 or len(body) < nv + nh + nv * nh:
        raise UsdradError(f"IES file {where!r}: {nv} x {nh} angles but {len(body)} numbers",
                          prim=prim)
    vert = np.array(body[:nv])
    horiz = np.array(body[nv:nv + nh])
    cd = np.array(body[nv + nh:nv + nh + nv * nh]).reshape(nh, nv) * mult * ballast
    if (np.any(np.diff(vert) <= 0) or np.any(np.diff(horiz) <= 0) or not np.all(np.isfinite(cd))
            or np.any(cd < 0)):
        raise UsdradError(f"IES file {where!r}: angles must increase and candela values be "
                          "finite and non-negative", prim=prim)
    return vert, horiz, cd


def resample(vert: np.ndarray, horiz: np.ndarray, cd: np.ndarray) -> np.ndarray:
    """The profile on ``GRID``: (181, 361) candela, rows the vertical angle (0 = nadir),
    columns the horizontal angle, with LM-63's horizontal symmetries unfolded."""
    tv = np.arange(GRID[0], dtype=np.float64)
    ph = np.arange(GRID[1], dtype=np.float64)
    last = horiz[-1]
    if horiz.size == 1:
        p = np.zeros_like(ph)
    elif last == 90:
        p = np.abs(((ph + 180) % 360) - 180)            # fold into [0, 180], then [0, 90]
        p = np.where(p > 90, 180 - p, p)
    elif last == 180:
        p = np.where(ph > 180, 360 - ph, ph)
    else:
        p = ph
    # bilinear in (vertical, horizontal), zero past the last vertical angle
    out = np.empty(GRID)
    for j, pj in enumerate(p):
        if horiz.size == 1:
            row = cd[0]
        else:
            h = np.clip(np.searchsorted(horiz, pj, side="right") - 1, 0, horiz.size - 2)
            f = np.clip((pj - horiz[h]) / (horiz[h + 1] - horiz[h]), 0.0, 1.0)
            row = (1 - f) * cd[h] + f * cd[h + 1]
        vals = np.interp(tv, vert, row, left=row[0], right=0.0)
        vals[tv > vert[-1]] = 0.0
        out[:, j] = vals
    return out


def read_ies(resolved: str, authored: str, normalize: bool, prim: str) -> np.ndarray:
    """The resampled profile (181, 361) of an IES file; with ``normalize`` divided by its mean
    over the sphere of directions (a profile that spreads the same power differently)."""
    try:
        with open(resolved, encoding="latin-1") as f:
            text = f.read()
    except OSError as exc:
        raise UsdradError(f"IES file {authored!r} cannot be read ({exc.strerror})",
                          prim=prim) from None
    grid = resample(*parse_ies(text, authored, prim))
    if normalize:
        t = np.radians(np.arange(GRID[0]))
        w = np.sin(t)
        w[0] = w[-1] = 0.0
        mean = float(np.sum(grid[:, :-1].mean(axis=1) * w) / np.sum(w))
        if not mean > 0:
            raise UsdradError(f"IES file {authored!r} emits nothing (all candela values 0)",
                              prim=prim)
        grid = grid / mean
    return grid
