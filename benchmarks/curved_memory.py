"""Memory and time of reading curved (subdivision) stages: the Open Chess Set and a stand-in
for usd-wg's Creases_SpinningPyramids (three semi-sharp crease pyramids,
``tests/support/subdiv.py``), each read in its own process (peak RSS is per process).

Per case: read wall time, peak RSS, patches, patch-tree leaves (world, and local copies kept
once per prototype), end caps, the stencils' size, the curved tables' size, and for the
pyramids the tracer's tessellation (triangles, seconds). ``--tolerance`` sets
``usdrad.usd.subdivision.TOLERANCE`` (0: isolate every irregular node to ``tree.DEPTH``, the
fixed-depth trees of before), so the levers can be compared on one machine.

    python benchmarks/curved_memory.py                       # both cases, default tolerance
    python benchmarks/curved_memory.py --tolerance 0         # fixed depth 10
    python benchmarks/curved_memory.py --case pyramids --json out.json

Figures measured on the project's 2-core machine (shared, load printed with each run) are in
docs/geometry.md ("Isolation tolerance and memory").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _shared() -> Path | None:
    for d in [ROOT, *ROOT.parents]:
        if (d / "shared" / "assets").is_dir():
            return d / "shared"
    env = os.environ.get("USDRAD_SHARED")
    return Path(env) if env else None


CHILD = r"""
import json, os, resource, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import numpy as np
from usdrad.usd import subdivision
if {tol!r} is not None:
    subdivision.TOLERANCE = {tol!r}
from usdrad.usd.read import read_stage
path = {path!r}
if path is None:
    from support.subdiv import crease_pyramids_stage
    path = crease_pyramids_stage(os.path.join({tmp!r}, "pyramids.usda"))
t = time.perf_counter()
s = read_stage(path)
out = dict(read_s=time.perf_counter() - t, patches=int(s.n_patches))
cv = s.curved
if cv is not None:
    trees = {{id(tr): tr for _, tr, _ in cv.stencils.values()}}
    out.update(leaves=int(cv.ctrl.shape[0]), local_leaves=int(getattr(
        cv.ctrl_local, "data", cv.ctrl_local).shape[0]), trees=len(trees),
        end_caps=sum(tr.end_caps for tr in trees.values()),
        stencil_mib=sum(tr.stencil.data.nbytes + tr.stencil.indices.nbytes
                        for tr in trees.values()) / 2**20,
        curved_mib=sum(getattr(cv, k).nbytes for k in (
            "node_child", "node_leaf", "ctrl", "ctrl_local", "shape", "shape_xform")) / 2**20)
if {tess!r}:
    from usdrad.trace.tracer import _tessellation, tolerances
    t = time.perf_counter()
    tris = _tessellation(s, tolerances(s))[0]
    out.update(tess_s=time.perf_counter() - t, triangles=int(tris.shape[0]))
out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
out["load"] = os.getloadavg()
print("RESULT " + json.dumps(out))
"""


def measure(case: str, tolerance: float | None) -> dict:
    """One case read in a fresh process: the figures above as a dict."""
    shared = _shared()
    if case == "chess":
        if shared is None:
            return {"skipped": "no shared/assets"}
        path = str(shared / "assets" / "stages" / "chess_dome.usda")
    else:
        path = None
    with tempfile.TemporaryDirectory() as tmp:
        code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), tol=tolerance,
                            path=path, tmp=tmp, tess=case == "pyramids")
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    line = [x for x in run.stdout.splitlines() if x.startswith("RESULT ")]
    if run.returncode or not line:
        return {"error": run.stderr.strip().splitlines()[-1:] or [f"rc {run.returncode}"]}
    return json.loads(line[-1][7:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["chess", "pyramids", "all"], default="all")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="subdivision.TOLERANCE (fraction of a mesh's extent; 0: depth 10)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()
    cases = ["pyramids", "chess"] if a.case == "all" else [a.case]
    res = {c: measure(c, a.tolerance) for c in cases}
    for c, r in res.items():
        print(c, " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in r.items()))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
