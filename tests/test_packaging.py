"""A regular (non-editable) install: the wheel holds every package and the schema, and the
RadiosityAPI schema registers from the installed copy."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", REPO, "--no-deps",
                          "-q", "-w", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    (path,) = out.glob("usdrad-*.whl")
    return path


@pytest.mark.slow
def test_wheel_holds_every_package_and_the_schema(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("plugInfo.json", "schema.usda", "generatedSchema.usda"):
        assert f"usdrad/schemas/{f}" in names
    # every package of the source tree is in the wheel (a new subpackage must be listed in
    # pyproject.toml's packages)
    for root, _, files in os.walk(os.path.join(REPO, "usdrad")):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(root, f), REPO).replace(os.sep, "/")
                assert rel in names, f"{rel} is not packaged"


@pytest.mark.slow
def test_schema_registers_from_an_installed_copy(wheel, tmp_path):
    target = tmp_path / "site"
    run = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                          "--target", str(target), str(wheel)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    probe = (
        "import usdrad, os\n"
        "from usdrad.usd import schema\n"
        "assert usdrad.__file__.startswith(os.environ['TARGET']), usdrad.__file__\n"
        "assert schema.schema_dir().startswith(os.environ['TARGET']), schema.schema_dir()\n"
        "assert schema.register()\n"
        "from pxr import Usd\n"
        "assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('RadiosityAPI') is not None\n"
        "print('ok')\n")
    env = dict(os.environ, PYTHONPATH=str(target), TARGET=str(target))
    env.pop("USDRAD_NO_SCHEMA", None)
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=300, env=env, cwd=str(tmp_path))
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr
