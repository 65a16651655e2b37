"""The demo pipeline end to end on the simulator's tiny city (one short epoch), and its reuse of finished steps."""

from __future__ import annotations

import json

import pytest

from hypliloc.sim.simulator import SimConfig
from hypliloc.demo import run_demo

FAST = {"epochs": 1, "batch_size": 2, "processes": 1, "num_workers": 0, "eval_batch_size": 4}


def test_demo_pipeline_and_rerun(tmp_path, capsys):
    out, data = tmp_path / "demo", tmp_path / "sim"
    res = run_demo(str(out), str(data), workers=1, progress=False, sim_config=SimConfig.tiny(), overrides=FAST)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["mean"] == res["mean"] and on_disk["split"] == "test"
    assert set(on_disk["baseline"]) == {"t_mean", "t_median", "r_mean", "r_median", "n"}
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert (out / "train" / "best.pt").exists()
    printed = capsys.readouterr().out
    assert "baseline (constant mean pose)" in printed and "of the baseline's" in printed
    assert "retrieval (nearest training range image)" in printed

    # a rerun reuses the simulation, the cache and the finished training
    mtime = (out / "train" / "last.pt").stat().st_mtime_ns
    run_demo(str(out), str(data), workers=1, progress=False, sim_config=SimConfig.tiny(), overrides=FAST)
    assert (out / "train" / "last.pt").stat().st_mtime_ns == mtime
    assert "reused" in capsys.readouterr().err

    # a different configuration over an existing run is refused, not silently mixed
    with pytest.raises(ValueError, match="another configuration"):
        run_demo(str(out), str(data), workers=1, progress=False, sim_config=SimConfig.tiny(),
                 overrides={**FAST, "lr": 0.5})


@pytest.mark.parametrize("argv, needle", [
    (["--epochs", "0"], "--epochs must be a positive integer, got 0"),
    (["--workers", "-1"], "--workers must be a positive integer, got -1"),
])
def test_a_bad_demo_flag_is_one_error_line(argv, needle, capsys):
    from hypliloc.demo import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_demo_data_path_that_is_a_file_is_one_error_line(tmp_path, capsys):
    from hypliloc.demo import main

    data = tmp_path / "a-file"
    data.write_text("")
    assert main(["--data", str(data), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()  # the step it was at, then the one error line
    errors = [line for line in err if "error:" in line]
    assert errors == [err[-1]] and err[-1].startswith("python -m hypliloc.demo: error: ") and str(data) in err[-1], err
    assert "Traceback" not in "\n".join(err)
