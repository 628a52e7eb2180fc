"""Files left behind: a bake killed outright (SIGKILL, no handler runs) after its temporary
file appeared leaves that file; the next command writing into the directory removes it, and
only it: its own naming, this machine, a process that is gone, the same owner. Temporary
names are short, so a legal 245-character output name works."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from support.hostile import FAST, good_stage, main, snapshot

from usdrad import files


def _temporaries(d):
    return sorted(n for n in os.listdir(d) if n.startswith("."))


@pytest.mark.slow
def test_sigkill_leftover_is_removed_by_the_next_bake(tmp_path, capfd):
    src = good_stage(str(tmp_path))
    out = tmp_path / "out.usda"
    # a bake that validates slowly: killed while its finished layer waits for the rename
    code = ("import sys, time; from usdrad.writer import validate; "
            "validate.validate = lambda *a: time.sleep(600) or []; "
            "from usdrad import cli; sys.exit(cli.main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, "bake", src, "-o", str(out), *FAST],
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not _temporaries(tmp_path):
        time.sleep(0.05)
    left = _temporaries(tmp_path)
    assert left, "the bake never wrote its temporary file"
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert _temporaries(tmp_path) == left and not out.exists()
    assert all(len(n) <= 40 for n in left), left        # short, whatever the output's name
    # an old-style name and another host's are not ours to remove
    foreign = [".out.usda.abc123.usda", ".usdrad-zzzzzz-1-abcdef.usda"]
    for n in foreign:
        (tmp_path / n).write_text("keep")
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST, "-q"])
    assert rc == 0, lines
    assert _temporaries(tmp_path) == sorted(foreign)
    assert out.exists()


def test_a_live_process_keeps_its_temporary(tmp_path, capfd):
    src = good_stage(str(tmp_path))
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        host = getattr(files, "_HOST", "000000")
        live = tmp_path / f".usdrad-{host}-{sleeper.pid}-abcdef.usda"
        dead = tmp_path / f".usdrad-{host}-{_dead_pid()}-ghijkl.usda"
        usd_sibling = tmp_path / f".usdrad-{host}-{_dead_pid()}-mnopqr.Xy12Zq"
        for p in (live, dead, usd_sibling):
            p.write_text("partial")
        rc, lines = main(capfd, ["bake", src, "-o", tmp_path / "out.usda", *FAST, "-q"])
        assert rc == 0, lines
        assert live.exists() and not dead.exists() and not usd_sibling.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_a_legal_245_character_output_name_works(tmp_path, capfd, ext):
    src = good_stage(str(tmp_path))
    out = tmp_path / ("b" * (245 - len(ext)) + ext)
    rc, lines = main(capfd, ["bake", src, "-o", out, *FAST, "-q"])
    assert rc == 0, lines
    assert out.exists() and _temporaries(tmp_path) == []


def test_an_output_name_too_long_is_refused_before_baking(tmp_path, capfd):
    src = good_stage(str(tmp_path))
    before = snapshot(tmp_path)
    rc, lines = main(capfd, ["bake", src, "-o", tmp_path / ("c" * 300 + ".usda"), *FAST])
    assert rc == 2 and len(lines) == 1 and "file name is longer than" in lines[0], lines
    assert snapshot(tmp_path) == before


def test_failed_report_leaves_no_temporary_and_the_old_set(tmp_path, capfd, monkeypatch):
    from usdrad import report

    src = good_stage(str(tmp_path))
    args = ["report", src, "--methods", "pathtrace", "--bases", "constant", "--levels", "0",
            "--samples", "2,4"]
    rc, lines = main(capfd, args)
    assert rc == 0, lines
    before = snapshot(tmp_path)

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report, "write_chart", broken)
    rc, lines = main(capfd, args)
    assert rc == 2 and "No space left on device" in lines[-1], lines
    assert snapshot(tmp_path) == before and _temporaries(tmp_path) == []
