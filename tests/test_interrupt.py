"""SIGINT / SIGTERM mid-bake: exit 130 / 143 with a message, the previous output intact and
no temporary file left behind. The signal reaches the main thread while worker threads
trace; the handler raises BakeInterrupted there, pending chunks are cancelled and nothing
is exported."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest
from support.stages import STAGES

import usdrad
from usdrad import cli
from usdrad.errors import BakeInterrupted
from usdrad.writer import validate as usdvalidate


def _sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture
def previous(tmp_path):
    src = tmp_path / "cornell_box.usda"
    shutil.copy(os.path.join(STAGES, "cornell_box.usda"), src)
    out = tmp_path / "cornell_box.radiosity.usda"
    usdrad.bake(str(src), str(out), level=0, samples=2, progress=False)
    return src, out, _sha(src), _sha(out)


@pytest.mark.parametrize("signum,status,name", [(signal.SIGINT, 130, "SIGINT"),
                                                (signal.SIGTERM, 143, "SIGTERM")])
@pytest.mark.slow
def test_signal_mid_bake_keeps_previous_output(previous, signum, status, name):
    src, out, src_sha, out_sha = previous
    # about 25 s of tracing on 2 cores; the signal comes as soon as the progress bar moves
    cmd = [sys.executable, "-m", "usdrad.cli", "bake", str(src), "-o", str(out), "--level", "5",
           "--samples", "256", "--threads", "2", "--progress"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE)
    seen = bytearray()
    started = threading.Event()

    def read():
        while chunk := proc.stderr.read1(4096):
            seen.extend(chunk)
            if re.search(rb"\| *[1-9][\d.]*[kMG]?/", seen):      # the bar has moved
                started.set()
        started.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert started.wait(60), "the bake never started"
    assert proc.poll() is None, seen.decode(errors="replace")
    t0 = time.perf_counter()
    proc.send_signal(signum)
    rc = proc.wait(60)
    reader.join(10)
    stopped_in = time.perf_counter() - t0
    lines = [s.strip() for s in seen.decode(errors="replace").replace("\r", "\n").splitlines()]
    messages = [s for s in lines if s.startswith("usdrad:")]
    assert rc == status, lines
    assert messages == [f"usdrad: interrupted by {name}; nothing written, previous output "
                        "left intact"], bytes(seen)[-300:]
    assert stopped_in < 5.0                    # pending chunks cancelled, not finished
    assert _sha(out) == out_sha and _sha(src) == src_sha
    assert sorted(os.listdir(out.parent)) == sorted([src.name, out.name])


def test_interrupt_between_export_and_rename(previous, monkeypatch, capfd):
    """A signal that lands while the finished layer is being validated: the temporary file
    goes, the previous output stays."""
    src, out, src_sha, out_sha = previous

    def interrupted(tmp, source):
        assert os.path.exists(tmp)
        raise BakeInterrupted(signal.SIGTERM)

    monkeypatch.setattr(usdvalidate, "validate", interrupted)
    capfd.readouterr()
    assert cli.main(["bake", str(src), "-o", str(out), "--level", "0", "--samples", "2"]) == 143
    assert capfd.readouterr().err.strip().splitlines() == [
        "usdrad: interrupted by SIGTERM; nothing written, previous output left intact"]
    assert _sha(out) == out_sha and _sha(src) == src_sha
    assert sorted(os.listdir(out.parent)) == sorted([src.name, out.name])


def test_signal_lost_inside_usd_still_stops_the_write(previous, monkeypatch, capfd):
    """USD imports its Python modules lazily from C++; a BakeInterrupted raised in there
    becomes a USD error and is lost. The handler's note of the signal still stops the bake
    before anything is renamed into place."""
    from usdrad.usd import read as usdread

    src, out, src_sha, out_sha = previous
    real = usdread.read_stage

    def swallowing(*a, **kw):
        try:                                       # what a C++ boundary does to it
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        except BaseException:  # noqa: BLE001
            pass
        return real(*a, **kw)

    monkeypatch.setattr(usdread, "read_stage", swallowing)
    capfd.readouterr()
    assert cli.main(["bake", str(src), "-o", str(out), "--level", "1", "--samples", "4"]) == 130
    assert capfd.readouterr().err.strip().splitlines() == [
        "usdrad: interrupted by SIGINT; nothing written, previous output left intact"]
    assert _sha(out) == out_sha and _sha(src) == src_sha
    assert sorted(os.listdir(out.parent)) == sorted([src.name, out.name])


def test_main_restores_signal_handlers(previous):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    src, out, _, _ = previous
    assert cli.main(["bake", str(src), "-o", str(out), "--level", "0", "--samples", "2",
                     "-q"]) == 0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
