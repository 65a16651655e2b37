"""hypliloc.precision: bfloat16 only where the device computes it natively, decided before the model is built.

The capability queries are monkeypatched, so both answers are tested on whatever CPU runs the suite: the ATen
capability (``torch.backends.cpu.get_cpu_capability``), the AMX / AVX512-BF16 queries (``torch.cpu``) and
``ONEDNN_MAX_CPU_ISA``. The training and evaluation entry points are checked to use the decided mode, to print one
precision line and to record it in run.json.
"""

from __future__ import annotations

import io
import json

import pytest
import torch

from hypliloc import precision as P
from hypliloc import train as train_module
from hypliloc.config import AMP_MODES

from tests.hypliloc.fakes import FakeLoss, FakeModel, fake_config, fake_datasets


def _cpu(monkeypatch, capability: str, amx: bool = False, avx512_bf16: bool = False, isa: str | None = None):
    """Make this CPU look like one with ``capability`` kernels and the given bfloat16 units."""
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
    if isa is None:
        monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    else:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", isa)


@pytest.mark.parametrize("amx, avx512_bf16", [(True, False), (False, True), (True, True)])
def test_avx512_kernels_with_a_bfloat16_unit_are_native(monkeypatch, amx, avx512_bf16):
    _cpu(monkeypatch, "AVX512", amx=amx, avx512_bf16=avx512_bf16)
    native, why = P.bf16_native("cpu")
    assert native and "natively" in why and "AVX512" in why
    assert P.resolve_amp("auto", "cpu")[0] == "bf16"


@pytest.mark.parametrize("capability, amx, isa", [
    ("AVX2", False, None),  # an AVX2-only CPU (AMD EPYC of this project's machines)
    ("AVX2", True, None),  # ATEN_CPU_CAPABILITY=avx2 on an AMX machine
    ("AVX512", False, None),  # AVX-512 without AMX or AVX512-BF16
    ("AVX512", True, "AVX2"),  # oneDNN capped below bfloat16
    ("AVX512", True, "avx512_core"),
    ("DEFAULT", False, None),
    ("NO AVX", False, None),
])
def test_everything_else_is_emulated_and_auto_is_float32(monkeypatch, capability, amx, isa):
    _cpu(monkeypatch, capability, amx=amx, isa=isa)
    native, why = P.bf16_native(torch.device("cpu"))
    assert not native and "emulation" in why
    mode, reason = P.resolve_amp("auto", "cpu")
    assert mode == "none" and reason.startswith("auto: ")


def test_explicit_modes_are_kept_and_unknown_ones_refused(monkeypatch):
    _cpu(monkeypatch, "AVX2")
    assert P.resolve_amp("none", "cpu") == ("none", "requested")
    mode, reason = P.resolve_amp("bf16", "cpu")
    assert mode == "bf16" and "though" in reason
    _cpu(monkeypatch, "AVX512", amx=True)
    assert P.resolve_amp("none", "cpu")[0] == "none" and P.resolve_amp("bf16", "cpu")[0] == "bf16"
    with pytest.raises(ValueError, match="'fp16'"):
        P.resolve_amp("fp16", "cpu")
    with pytest.raises(ValueError, match="'tpu7'"):
        P.bf16_native("tpu7")
    assert set(AMP_MODES) == {"auto", "none", "bf16"}


def test_cuda_without_cuda_is_not_native(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert P.bf16_native("cuda") == (False, "CUDA is not available")
    assert P.resolve_amp("auto", "cuda:0")[0] == "none"


def test_record_and_announce(monkeypatch):
    _cpu(monkeypatch, "AVX2")
    for requested, resolved, warned in (("auto", "none", False), ("none", "none", False), ("bf16", "bf16", True)):
        record = P.precision_record(requested, "cpu")
        assert record == {"requested": requested, "resolved": resolved, "reason": record["reason"],
                          "bf16_native": False}
        out = io.StringIO()
        P.announce(record, file=out)
        lines = out.getvalue().splitlines()
        assert lines[0].startswith("precision: " + ("bfloat16 autocast" if resolved == "bf16" else "float32"))
        assert len(lines) == (2 if warned else 1)
        if warned:
            assert lines[1].startswith("warning: ") and "5.7x" in lines[1]
    _cpu(monkeypatch, "AVX512", amx=True)
    out = io.StringIO()
    P.announce(P.precision_record("auto", "cpu"), file=out)
    assert out.getvalue().splitlines() == ["precision: bfloat16 autocast (auto: this CPU computes bfloat16 natively: "
                                           "ATen capability AVX512, AMX)"]


@pytest.mark.parametrize("native", [False, True])
def test_train_decides_auto_before_building_the_model(tmp_path, monkeypatch, capsys, native):
    """With ``model=None`` train builds the model itself: the precision is decided first, the training step
    computes in the decided mode, and the decision is printed once and kept in run.json (config.json keeps
    "auto", so a resume decides again)."""
    _cpu(monkeypatch, "AVX512" if native else "AVX2", amx=native)
    events = []
    real_record = train_module.precision_record

    def record(requested, device):
        events.append("precision")
        return real_record(requested, device)

    def build(config):
        events.append("model")
        return FakeModel(0.0)

    seen = []
    real_step = train_module.TrainStep

    def step(model, loss_fn, amp):
        seen.append(amp)
        return real_step(model, loss_fn, amp=amp)

    monkeypatch.setattr(train_module, "precision_record", record)
    monkeypatch.setattr(train_module, "build_model_from_config", build)
    monkeypatch.setattr(train_module, "TrainStep", step)
    config = fake_config(epochs=1, amp="auto")
    train_module.train(config, None, tmp_path, model=None, loss_fn=FakeLoss(0.0, -3.0), datasets=fake_datasets(),
                       progress=False)
    assert events[:2] == ["precision", "model"]
    assert seen == ["bf16" if native else "none"]
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("precision: ")]
    assert len(lines) == 1
    assert lines[0].startswith("precision: bfloat16 autocast (" if native else "precision: float32 (")
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["precision"]["requested"] == "auto" and run["precision"]["bf16_native"] is native
    assert run["precision"]["resolved"] == ("bf16" if native else "none")
    assert json.loads((tmp_path / "config.json").read_text())["amp"] == "auto"


def test_train_step_refuses_an_undecided_mode():
    with pytest.raises(ValueError, match="'auto'"):
        train_module.TrainStep(FakeModel(0.0), FakeLoss(0.0, -3.0), amp="auto")


def test_the_warning_quotes_the_committed_measurement():
    """The slowdown the warning names is the one in docs/runs/train-speed/amd-epyc-avx2.md (examples/hypliloc/studies/train_speed.py
    on an AVX2-only CPU): its fp32 and bf16 median steps, and their ratio."""
    import re
    from pathlib import Path

    record = (Path(__file__).resolve().parents[2] / "docs/runs/train-speed/amd-epyc-avx2.md").read_text()
    step = {m.group(1): float(m.group(2)) for m in re.finditer(r"^\| (fp32|bf16) \| ([0-9.]+) \|", record, re.M)}
    out = io.StringIO()
    P.announce({"requested": "bf16", "resolved": "bf16", "reason": "requested", "bf16_native": False}, file=out)
    warning = out.getvalue().splitlines()[1]
    assert "AVX2" in record and "AVX2" in warning
    assert f"{step['bf16'] / step['fp32']:.1f}x" in warning
    assert f"{step['bf16']:.2f} against {step['fp32']:.2f} s" in warning
