"""README.md and docs/hypliloc.md against the committed records they quote: README's comparison of training steps
("takes X s there against Y s here") is the fp32 median steps of docs/runs/train-speed/amd-epyc-avx2.md (an
AVX2-only EPYC) and amd-epyc-avx2-forced.md (the demo records' machine running the AVX2 kernels); hypliloc.md's
probe figures are those of docs/runs/demo-probes."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RECORDS = ROOT / "docs" / "runs" / "train-speed"


def fp32_step(name: str) -> str:
    """The fp32 row's median step (seconds, as printed) of a train_speed record."""
    match = re.search(r"^\| fp32 \| ([0-9.]+) \|", (RECORDS / name).read_text(), re.M)
    assert match, f"{name} has no fp32 row"
    return match.group(1)


def test_the_readme_step_times_are_the_records():
    readme = " ".join((ROOT / "README.md").read_text().split())
    there, here = fp32_step("amd-epyc-avx2.md"), fp32_step("amd-epyc-avx2-forced.md")
    assert f"takes {there} s there against {here} s here with the AVX2 kernels" in readme
    assert "ATen capability AVX2" in (RECORDS / "amd-epyc-avx2.md").read_text()


def test_hypliloc_md_quotes_the_demo_probe_records():
    """docs/hypliloc.md ("The demo") gives each probe under docs/runs/demo-probes as "`NAME` (...) MEAN / MEDIAN m",
    read here from the probe's metrics.json."""
    import json

    doc = " ".join((ROOT / "docs" / "hypliloc.md").read_text().split())
    probes = sorted((ROOT / "docs" / "runs" / "demo-probes").glob("*/metrics.json"))
    assert probes
    for metrics in probes:
        mean = json.loads(metrics.read_text())["mean"]
        name = metrics.parent.name
        assert re.search(rf"`{name}` \([^)]*\) {mean['t_mean']:.2f} / {mean['t_median']:.2f} m", doc), name


def test_data_md_gives_the_cache_keys_the_code_computes():
    import dataclasses

    from hypliloc.data.preprocess import PRESETS

    doc = " ".join((ROOT / "docs" / "data.md").read_text().split())
    for name, config in PRESETS.items():
        assert f"`{name}`: `{config.key()}`" in doc, name
    world = ", ".join(f"`{dataclasses.replace(c, rotation_frame='world').key()}`" for c in PRESETS.values())
    assert world in doc


def test_reproduce_oxford_quotes_the_bench_record():
    import json

    record = json.loads((ROOT / "docs" / "runs" / "bench" / "amd-epyc-avx512bf16" / "bench.json").read_text())["float32"]
    doc = " ".join((ROOT / "docs" / "reproduce-oxford.md").read_text().split())
    assert f"takes {record['latency_ms']:.1f} ms on a 2-core AMD EPYC ({record['cpu_time_ms']:.1f} ms of CPU time" in doc


def test_no_record_names_a_directory_of_the_machine_it_ran_on():
    """Every committed record under docs/runs holds paths relative to its run's root (hypliloc.record, the study
    scripts' reports), never a machine's home, work or temporary directory."""
    offenders = []
    for path in (ROOT / "docs" / "runs").rglob("*"):
        if path.is_file() and path.suffix in (".md", ".json", ".toml", ".csv", ".txt"):
            text = path.read_text()
            offenders += [f"{path.relative_to(ROOT)}: {m}" for m in re.findall(r"(?<![\w.])/(?:work|tmp|root|home)/\S*", text)]
    assert offenders == []


def test_hypliloc_md_quotes_the_point_branch_fit_record():
    """docs/hypliloc.md's farthest-point-sampling note gives the 64-scan fit of each centroid choice and the
    constant pose's error as docs/runs/point-branch/fit-64.json has them."""
    import json

    doc = " ".join((ROOT / "docs" / "hypliloc.md").read_text().split())
    fit = json.loads((ROOT / "docs" / "runs" / "point-branch" / "fit-64.json").read_text())
    runs = {name: f"{run['t_l1_train_mode']:.3f}" for name, run in fit["variants"].items()}
    assert (f"could not fit {fit['scans']} training scans that way ({fit['steps']} steps: translation error "
            f"{runs['prefix-shuffled']} against the constant pose's {fit['constant_t_l1']:.3f}; "
            f"{runs['fps-shuffled']} with `\"fps\"`; {runs['prefix-fixed']} with the same first K points") in doc
