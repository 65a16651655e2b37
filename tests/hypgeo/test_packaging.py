"""What the hypgeo wheel ships and claims: the PEP 561 marker py.typed and the LICENSE its SPDX metadata names, and
a torch range that is the tested range: its floor is the torch the suite runs under (the Makefile's pin, which
.ci/run installs), its top the torch .ci/torch-range runs tests/hypgeo under, its bound the next minor release."""

import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]
#: the two projects of the repository, by directory: the library and the worked example
PROJECTS = {"hypgeo": ROOT, "hypliloc": ROOT / "examples" / "hypliloc"}


def _torch_requirement(project_dir: Path) -> Requirement:
    deps = tomllib.loads((project_dir / "pyproject.toml").read_text())["project"]["dependencies"]
    (torch_dep,) = [Requirement(d) for d in deps if Requirement(d).name == "torch"]
    return torch_dep


def _makefile_torch() -> Version:
    pin = re.search(r"^TORCH\s*:=\s*torch==([\d.]+)\s*$", (ROOT / "Makefile").read_text(), re.M)
    assert pin, "the Makefile pins no torch"
    return Version(pin.group(1))


def _torch_range_torch() -> Version:
    pin = re.search(r"^torch_version=([\d.]+)\s*$", (ROOT / ".ci" / "torch-range").read_text(), re.M)
    assert pin, ".ci/torch-range names no torch_version"
    return Version(pin.group(1))


def _bounds(req: Requirement) -> tuple[Version, Version]:
    """The ``>=`` and ``<`` versions of a requirement that is exactly one of each (else the test fails)."""
    ops = {spec.operator: Version(spec.version) for spec in req.specifier}
    assert len(req.specifier) == 2 and set(ops) == {">=", "<"}, f"{req} is not of the form torch>=A,<B"
    return ops[">="], ops["<"]


def test_wheel_ships_py_typed_and_the_license(tmp_path):
    """Build the wheel from a copy of the sources (no network, no build isolation) and look inside: py.typed, the
    modules, the LICENSE under the dist-info's licenses/, and the SPDX License-Expression in the metadata."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "hypgeo", src / "hypgeo", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    out = tmp_path / "wheel"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w", str(out), str(src)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    (wheel,) = out.glob("hypgeo-*.whl")
    archive = zipfile.ZipFile(wheel)
    names = archive.namelist()
    assert "hypgeo/py.typed" in names
    assert "hypgeo/_rowwise.py" in names and "hypgeo/nn/maps.py" in names
    (license_name,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert archive.read(license_name) == (ROOT / "LICENSE").read_bytes()
    (metadata,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    headers = archive.read(metadata).decode().split("\n\n", 1)[0].splitlines()
    assert "License-Expression: MIT" in headers and "License-File: LICENSE" in headers
    assert not any(h.startswith("License:") for h in headers)  # the old free-text field, deprecated


def test_both_projects_name_an_spdx_license_and_ship_its_file():
    """Each pyproject.toml has the SPDX string (not the deprecated table) and its license-files exist in its own
    directory (setuptools takes them from there); the example's copy is the repository's LICENSE."""
    for name, project_dir in PROJECTS.items():
        project = tomllib.loads((project_dir / "pyproject.toml").read_text())["project"]
        assert project["license"] == "MIT", name
        assert project["license-files"] == ["LICENSE"], name
        assert (project_dir / "LICENSE").read_bytes() == (ROOT / "LICENSE").read_bytes(), name


def test_torch_floor_is_the_tested_torch():
    """The range's lower bound is the major.minor of the Makefile's pin, and the pin satisfies the range."""
    floor, _ = _bounds(_torch_requirement(ROOT))
    pin = _makefile_torch()
    assert floor == Version(f"{pin.major}.{pin.minor}")
    assert _torch_requirement(ROOT).specifier.contains(pin)


def test_torch_bound_is_the_next_minor_above_the_top_tested_torch():
    """The top of the range is the torch .ci/torch-range tests under: it satisfies the range, the exclusive bound
    is the next minor release above it (nothing untested newer is claimed, nothing tested is excluded), and it is
    at least the Makefile's pin. .ci/run calls .ci/torch-range, so CI tests that top."""
    req = _torch_requirement(ROOT)
    _, bound = _bounds(req)
    top = _torch_range_torch()
    assert req.specifier.contains(top), f"{req} excludes the torch {top} that .ci/torch-range tests"
    assert bound == Version(f"{top.major}.{top.minor + 1}"), f"{req}: the bound is not the minor above {top}"
    assert top >= _makefile_torch()
    commands = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
                if line.strip() and not line.lstrip().startswith("#")]
    assert ".ci/torch-range" in commands, ".ci/run does not run .ci/torch-range"
    assert commands.index("make test") < commands.index(".ci/torch-range")


def test_the_example_claims_the_library_torch_range():
    """hypliloc's torch requirement is hypgeo's range, so installing the example claims no torch the tests skip."""
    assert _torch_requirement(PROJECTS["hypliloc"]).specifier == _torch_requirement(ROOT).specifier
