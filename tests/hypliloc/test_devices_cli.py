"""Every command meets a wrong ``--device`` the same way: exit status 2, one ``PROG: error:`` line on stderr naming
the device (after argparse's usage lines, where argparse refuses it), no traceback.

The commands are hypliloc.cli's subcommands and the demo (``python -m hypliloc.demo``). Those with a ``--device``
flag resolve it with ``hypliloc.distributed.resolve_device`` (or refuse it in their flag's choices); those without
one (show, simulate, preprocess, the demo) refuse the flag itself as an unrecognized argument."""

from __future__ import annotations

import re

import pytest
import torch

from hypliloc import checkpoint as C
from hypliloc import demo
from hypliloc.cli import COMMANDS, build_parser, main
from hypliloc.distributed import resolve_device

#: "cuda" is a wrong device only on a machine without CUDA; "cuda:99" is one on either (no CUDA, or no 100th GPU)
WRONG = ["gpu", "cuda:x", "cuda:99", "CUDA", "cpu:0"] + ([] if torch.cuda.is_available() else ["cuda"])
ERROR_LINE = re.compile(r"^(hypliloc( [a-z]+)?|python -m hypliloc\.demo): error: ")


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A checkpoint of the tiny model (untrained weights) that evaluate loads and fits to tiny_cache."""
    from hypliloc.model import build_model

    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    config = {"model": "tiny", "model_overrides": {}}
    C.atomic_save({"format": C.FORMAT, "epoch": 1, "config": config, "model": build_model("tiny").state_dict()}, path)
    return path


def _argv(command, tmp_path, tiny_cache, tiny_checkpoint) -> list[str]:
    """Arguments that take ``command`` as far as its device: valid otherwise (so the device is what is refused)."""
    return {
        "train": ["--data", str(tiny_cache), "--out", str(tmp_path / "run"), "--no-progress"],
        "evaluate": ["--checkpoint", str(tiny_checkpoint), "--data", str(tiny_cache), "--out", str(tmp_path / "e"),
                     "--no-progress"],
        "bench": ["--runs", "1", "--warmup", "0"],
        "preprocess": ["--dataset", "sim", "--root", str(tmp_path), "--no-progress"],
        "simulate": ["--out", str(tmp_path / "sim"), "--no-progress"],
        "show": ["--data", str(tiny_cache), "--out", str(tmp_path / "show.png")],
        "demo": ["--out", str(tmp_path / "demo"), "--data", str(tmp_path / "sim"), "--no-progress"],
    }[command]


def takes_device(command: str, capsys) -> bool:
    """Whether ``command``'s --help lists a --device flag."""
    if command == "demo":
        with pytest.raises(SystemExit):
            demo.main(["--help"])
        text = capsys.readouterr().out
    else:
        text = build_parser(only=command).subcommands[command].format_help()
    return "--device" in text


def _run(command: str, argv: list[str], capsys) -> tuple[int, list[str]]:
    try:
        rc = demo.main(argv) if command == "demo" else main([command, *argv])
    except SystemExit as stop:  # argparse's refusal
        rc = stop.code
    return rc, capsys.readouterr().err.strip().splitlines()


def test_the_commands_are_all_here(capsys):
    assert set(COMMANDS) == {"train", "evaluate", "bench", "preprocess", "simulate", "show"}  # a new one: add it
    assert {c for c in [*COMMANDS, "demo"] if takes_device(c, capsys)} == {"train", "evaluate", "bench"}


@pytest.mark.parametrize("device", WRONG)
@pytest.mark.parametrize("command", [*COMMANDS, "demo"])
def test_a_wrong_device_is_one_error_line(command, device, capsys, tmp_path, tiny_cache, tiny_checkpoint):
    device_flag = takes_device(command, capsys)
    rc, err = _run(command, [*_argv(command, tmp_path, tiny_cache, tiny_checkpoint), "--device", device], capsys)
    assert rc == 2, err
    assert not any("Traceback" in line for line in err), err
    errors = [line for line in err if ERROR_LINE.match(line)]
    assert len(errors) == 1, err
    assert repr(device) in errors[0] or f"--device {device}" in errors[0], errors[0]
    if len(err) > 1:  # argparse refused it: its usage lines come first
        assert err[0].startswith("usage: ") and err[-1] == errors[0], err
    if device_flag:
        assert errors[0].startswith(f"hypliloc {command}: error: "), errors[0]
    else:
        assert "unrecognized arguments: --device" in errors[0], errors[0]
    assert not (tmp_path / "run").exists() and not (tmp_path / "sim").exists()  # refused before any work


@pytest.mark.parametrize("device", ["gpu", "cuda:x"])
def test_a_wrong_device_in_a_config_file_is_one_error_line(device, capsys, tmp_path, tiny_cache):
    f = tmp_path / "c.toml"
    f.write_text(f'[bench]\ndevice = "{device}"\nruns = 1\nwarmup = 0\n[train]\ndevice = "{device}"\n')
    rc, err = _run("bench", ["--config", str(f)], capsys)
    assert rc == 2 and len(err) == 1 and err[0].startswith("hypliloc bench: error: unknown device"), err
    rc, err = _run("train", ["--config", str(f), "--data", str(tiny_cache), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and len(err) == 1 and err[0].startswith("hypliloc train: error: "), err
    assert f"device = {device!r} is not one of" in err[0]


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu") == resolve_device(torch.device("cpu"))
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    for name in ("gpu", "cuda:x", "cuda:", "cpu:0", "CUDA", "cuda:-1"):
        with pytest.raises(ValueError, match=f"unknown device {re.escape(repr(name))}; use auto, cpu, cuda or cuda:K"):
            resolve_device(name)
    want = "this machine has" if torch.cuda.is_available() else "torch.cuda.is_available\\(\\) is False"
    with pytest.raises(ValueError, match=want):
        resolve_device("cuda:99")


def test_bench_resolves_auto_before_its_subprocesses(capsys):
    """``--device auto`` reaches the measuring subprocesses as the device it names (it once failed there)."""
    import json

    assert main(["bench", "--device", "auto", "--runs", "1", "--warmup", "0", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["device"].split()[0] == ("cuda:0" if torch.cuda.is_available() else "cpu")
