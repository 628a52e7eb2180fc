"""How long the command takes to say nothing: ``usdrad --help`` and ``usdrad --version``
against ``python -c "import numpy"`` (the target: ``--help`` within 4x numpy's import) and
against what a command that works imports (``import usdrad.bake``: numba, pxr, Embree).

    python benchmarks/cli_startup.py             # median of 7 runs each, load printed
    python benchmarks/cli_startup.py --runs 15

Each run is a fresh interpreter (``sys.executable``) with this checkout first on
``PYTHONPATH``; the runs of the commands are interleaved so that a change of load touches
all alike. Exits 1 when ``--help`` is over the target (a measurement, not a test: the
suite checks the cause, that the CLI module imports neither pxr nor numba,
``tests/test_architecture.py``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: ``--help`` may take at most this multiple of ``import numpy`` (issue 25).
TARGET = 4.0
COMMANDS = {
    "python -c 'import numpy'": ["-c", "import numpy"],
    "usdrad --help": ["-m", "usdrad", "--help"],
    "usdrad --version": ["-m", "usdrad", "--version"],
    "usdrad bake --help": ["-m", "usdrad", "bake", "--help"],
    "python -c 'import usdrad.bake'": ["-c", "import usdrad.bake"],
}


def once(args: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], env=env, check=True, stdout=subprocess.DEVNULL,
                   cwd=REPO)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7, help="runs per command (default: 7)")
    args = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for argv in COMMANDS.values():        # warm the file cache (and numba's index) once
        once(argv, env)
    times: dict[str, list[float]] = {k: [] for k in COMMANDS}
    load0 = os.getloadavg()[0]
    for _ in range(args.runs):
        for name, argv in COMMANDS.items():
            times[name].append(once(argv, env))
    load1 = os.getloadavg()[0]
    base = statistics.median(times["python -c 'import numpy'"])
    print(f"load average {load0:.2f} -> {load1:.2f} on {os.cpu_count()} cores, "
          f"{args.runs} runs each, {sys.executable}\n")
    print("| command | median s | min s | max s | x numpy |")
    print("|---|---:|---:|---:|---:|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| `{name}` | {med:.3f} | {min(ts):.3f} | {max(ts):.3f} | {med / base:.1f} |")
    ratio = statistics.median(times["usdrad --help"]) / base
    ok = ratio <= TARGET
    print(f"\nusdrad --help: {ratio:.1f}x numpy's import (target <= {TARGET:g}x): "
          f"{'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
