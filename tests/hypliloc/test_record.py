"""hypliloc.record: a finished demo's record, with no absolute path of the machine it ran on; and the demo records
committed under docs/runs/demo hold what the docs say a record holds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hypliloc.record import DEMO_FILES, describe_demo, relative_paths, write_demo_record

REPO = Path(__file__).resolve().parents[2]
RECORDS = sorted(p for p in (REPO / "docs" / "runs" / "demo").glob("*") if p.is_dir())


def _fake_demo(root: Path) -> Path:
    out = root / "runs" / "demo"
    (out / "train").mkdir(parents=True)
    head = {"t_mean": 12.0, "t_median": 9.0, "r_mean": 8.0, "r_median": 2.0}
    metrics = {"mean": head, "baseline": {**head, "t_mean": 140.0}, "retrieval": head, "epoch": 11,
               "heads": {"3d": head, "sph": head, "fused": head},
               "checkpoint": str(out / "train" / "best.pt"), "cache": "/elsewhere/data/sim/hypliloc_cache/sim-x"}
    (out / "metrics.json").write_text(json.dumps(metrics))
    (out / "timings.json").write_text(json.dumps({"simulate_s": 130.0, "train_s": 500.0}))
    run = {"command": [str(root / ".venv/bin/python"), "-m", "hypliloc.demo"], "git": {"commit": "abc"},
           "machine": {"cpu_model": "Some CPU", "cpu_capability": "AVX2", "cores": 2, "threads": 1},
           "precision": {"requested": "auto", "resolved": "none"}, "data": {"cache": str(root / "data")}}
    (out / "train" / "run.json").write_text(json.dumps(run))
    (out / "train" / "epochs.csv").write_text("epoch,train/loss\n1,0.5\n")
    (out / "train" / "config.toml").write_text(f'data = "{root}/data/sim/hypliloc_cache/sim-x"\n')
    (out / "trajectory.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    return out


def test_relative_paths():
    root = Path("/a/clone")
    data = {"x": ["/a/clone/runs/demo", "/a/clone", "/b/c/d", "text", 3], "y": {"z": "/a/clone/data"}}
    assert relative_paths(data, root) == {"x": ["runs/demo", ".", ".../c/d", "text", 3], "y": {"z": "data"}}


def test_demo_record_has_no_absolute_path_and_sums_the_seconds(tmp_path):
    out = _fake_demo(tmp_path)
    dest = tmp_path / "record"
    summary = write_demo_record(out, dest, root=tmp_path, wall_s={"install": 90.0, "demo": 600.0},
                                env={"ATEN_CPU_CAPABILITY": "avx2"})
    assert sorted(p.name for p in dest.iterdir()) == sorted([*DEMO_FILES, "record.json"])
    for path in dest.iterdir():
        assert str(tmp_path).encode() not in path.read_bytes(), path.name
    assert (dest / "trajectory.png").read_bytes() == (out / "trajectory.png").read_bytes()
    assert json.loads((dest / "metrics.json").read_text())["checkpoint"] == "runs/demo/train/best.pt"
    assert json.loads((dest / "metrics.json").read_text())["cache"] == ".../hypliloc_cache/sim-x"
    assert (dest / "config.toml").read_text() == 'data = "data/sim/hypliloc_cache/sim-x"\n'
    assert summary["seconds"]["wall"] == {"install": 90.0, "demo": 600.0, "total": 690.0}
    assert summary["env"] == {"ATEN_CPU_CAPABILITY": "avx2"}
    assert set(summary["heads"]) == {"3d", "sph", "fused"} and summary["machine"]["cpu_capability"] == "AVX2"
    assert json.loads((dest / "record.json").read_text()) == summary


def test_describe_demo_names_the_machine_the_time_and_the_errors(tmp_path):
    summary = write_demo_record(_fake_demo(tmp_path), tmp_path / "record", root=tmp_path,
                                wall_s={"install": 90.0, "demo": 630.4}, env={"ATEN_CPU_CAPABILITY": "avx2"})
    assert describe_demo(summary) == (
        "commit abc, Some CPU (ATen AVX2, float32), 2 cores, env ATEN_CPU_CAPABILITY=avx2: 12 min 0 s in all "
        "(install 90 s, demo 630 s: simulate 130 s, train 500 s); test mean 12.00 m / 8.00 deg (median 9.00 m / "
        "2.00 deg) against the constant pose's 140.00 m / 8.00 deg; heads 3d 12.00 m, sph 12.00 m, fused 12.00 m")
    summary["precision"]["resolved"] = "bf16"
    del summary["seconds"]["wall"]
    summary["env"] = {}
    assert describe_demo(summary).startswith("commit abc, Some CPU (ATen AVX2, bfloat16 autocast), 2 cores: "
                                             "simulate 130 s, train 500 s; test mean 12.00 m")


def test_an_unfinished_demo_is_refused_naming_the_file(tmp_path):
    out = _fake_demo(tmp_path)
    (out / "train" / "epochs.csv").unlink()
    with pytest.raises(FileNotFoundError, match="epochs.csv"):
        write_demo_record(out, tmp_path / "record", root=tmp_path)
    assert not (tmp_path / "record").exists()


@pytest.mark.parametrize("flags, message", [
    (["--wall", "install"], "--wall wants NAME=SECONDS, got 'install'"),
    (["--wall", "install=fast"], "--wall wants NAME=SECONDS, got install='fast'"),
    (["--env", "=x"], "--env wants VAR=VALUE"),
])
def test_cli_mistakes_are_one_error_line(tmp_path, flags, message):
    out = _fake_demo(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "hypliloc.record", "--demo", str(out), "--out",
                           str(tmp_path / "record"), *flags], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("record", RECORDS, ids=[p.name for p in RECORDS])
def test_committed_demo_records_are_complete(record):
    """Every committed demo record has its files, names its machine and precision, and reports every head."""
    assert sorted(p.name for p in record.iterdir()) == sorted([*DEMO_FILES, "record.json"])
    summary = json.loads((record / "record.json").read_text())
    assert {"cpu_model", "cpu_capability", "cores", "threads"} <= summary["machine"].keys()
    assert summary["precision"]["resolved"] in ("none", "bf16")
    assert {"3d", "sph", "fused"} <= summary["heads"].keys()
    assert summary["seconds"]["wall"]["total"] > 0
    for path in record.iterdir():
        data = path.read_bytes()
        assert not any(p in data for p in (b"/tmp/", b"/root/", b"/home/", b"/work/")), path.name
    assert (record / "trajectory.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("record", RECORDS, ids=[p.name for p in RECORDS])
def test_the_readme_quotes_every_committed_demo_record(record):
    """README.md gives each record's machine, time and errors as hypliloc.record.describe_demo words them."""
    summary = json.loads((record / "record.json").read_text())
    readme = " ".join((REPO / "README.md").read_text().split())
    assert describe_demo(summary) in readme, f"README.md lacks: {describe_demo(summary)}"
