"""What the hypgeo wheel ships and claims: the PEP 561 marker py.typed, and a torch range whose floor is the torch
the suite runs under (the Makefile's pin, which .ci/run installs)."""

import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_ships_py_typed(tmp_path):
    """Build the wheel from a copy of the sources (no network, no build isolation) and look inside."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "hypgeo", src / "hypgeo", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    out = tmp_path / "wheel"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w", str(out), str(src)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    (wheel,) = out.glob("hypgeo-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "hypgeo/py.typed" in names
    assert "hypgeo/_rowwise.py" in names and "hypgeo/nn/maps.py" in names


def test_torch_floor_is_the_tested_torch():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (torch_dep,) = [d for d in deps if re.match(r"torch\b", d)]
    floor = re.fullmatch(r"torch>=([\d.]+)", torch_dep.replace(" ", ""))
    assert floor, f"torch requirement {torch_dep!r} is not a plain lower bound"
    pin = re.search(r"^TORCH\s*:=\s*torch==([\d.]+)", (ROOT / "Makefile").read_text(), re.M)
    assert pin, "the Makefile pins no torch"
    assert tuple(int(p) for p in floor.group(1).split(".")) == tuple(int(p) for p in pin.group(1).split(".")[:2])
