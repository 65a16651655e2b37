"""The one place that decides the autocast precision of a run: bfloat16 where the device computes it natively.

Where bfloat16 is only emulated it is far slower than float32. Measured on a 2-core AMD EPYC (ATen capability
AVX2, no AMX or AVX512-BF16) with torch 2.13: one training step of the ``tiny`` preset (batch 16, one thread,
forward + backward + Adam) took 1.31 s under bfloat16 autocast against 0.23 s in float32, 5.7x
(``examples/hypliloc/studies/train_speed.py``, docs/runs/train-speed/amd-epyc-avx2.md). So ``amp="auto"`` (``TrainConfig.amp``,
``hypliloc evaluate --amp``) picks bfloat16 only where :func:`bf16_native` says the device computes it natively, and
an explicit ``"bf16"`` on any other device still runs, with one warning line (:func:`announce`).

* :func:`bf16_native` ``(device) -> (native, reason)``: what is checked, per device type;
* :func:`resolve_amp` ``(requested, device) -> (mode, reason)``: ``"auto"`` to ``"bf16"`` or ``"none"``;
* :func:`precision_record`: the same as run.json's ``"precision"`` entry (requested, resolved, reason, bf16_native);
* :func:`announce`: what a run prints once (rank 0) about its record: the precision line, and the warning.
"""

from __future__ import annotations

import os
import sys

import torch

from hypliloc.config import AMP_MODES

__all__ = ["bf16_native", "resolve_amp", "precision_record", "announce"]

#: ONEDNN_MAX_CPU_ISA values below AVX512_CORE_BF16: oneDNN capped at one of them has no bfloat16 instructions
_ISAS_WITHOUT_BF16 = frozenset({"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE",
                                "AVX512_CORE_VNNI"})

#: what the computation is called in the printed line, per resolved mode
_NAMES = {"none": "float32", "bf16": "bfloat16 autocast"}


def _cpu_query(name: str) -> bool:
    """``torch.cpu.<name>()``: a private query of torch's, False where this torch has none."""
    query = getattr(torch.cpu, name, None)
    return bool(query()) if callable(query) else False


def bf16_native(device: torch.device | str) -> tuple[bool, str]:
    """Whether ``device`` computes bfloat16 natively, and a short reason naming what was checked.

    * CUDA: ``torch.cuda.is_bf16_supported(including_emulation=False)`` on that device (compute capability 8.0
      or above, or ROCm); a GPU that only emulates bfloat16 counts as not native.
    * CPU: native only when both hold: the ATen kernels in use are the AVX-512 ones
      (``torch.backends.cpu.get_cpu_capability() == "AVX512"``, so ``ATEN_CPU_CAPABILITY=avx2`` makes it not
      native, as does any non-x86 CPU), and the CPU has AMX tiles or AVX512-BF16 (``torch.cpu._is_amx_tile_supported``
      / ``torch.cpu._is_avx512_bf16_supported``, private: absent ones count as False). ``ONEDNN_MAX_CPU_ISA`` set to
      an ISA below AVX512_CORE_BF16 (``AVX2``, ``AVX512_CORE``, ...) makes it not native too.
    * any other device type: not native (nothing is checked).

    Raises:
        ValueError: ``device`` names no torch device (named).
    """
    try:
        device = torch.device(device)
    except RuntimeError as err:
        raise ValueError(f"unknown device {device!r}: {err}") from err
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "CUDA is not available"
        with torch.cuda.device(device):
            native = torch.cuda.is_bf16_supported(including_emulation=False)
            name = torch.cuda.get_device_name()
        verdict = "computes bfloat16 natively" if native else "does not compute bfloat16 natively"
        return native, f"{device} ({name}) {verdict} (torch.cuda.is_bf16_supported(including_emulation=False))"
    if device.type != "cpu":
        return False, f"no bfloat16 check for device type {device.type!r}: taken as not native"
    capability = torch.backends.cpu.get_cpu_capability()
    units = [n for q, n in (("_is_amx_tile_supported", "AMX"), ("_is_avx512_bf16_supported", "AVX512-BF16"))
             if _cpu_query(q)]
    found = f"ATen capability {capability}, " + ("/".join(units) if units else "no AMX/AVX512-BF16")
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "").strip().upper()
    if isa in _ISAS_WITHOUT_BF16:
        return False, f"this CPU computes bfloat16 by emulation: ONEDNN_MAX_CPU_ISA={isa} ({found})"
    if capability == "AVX512" and units:
        return True, f"this CPU computes bfloat16 natively: {found}"
    return False, f"this CPU computes bfloat16 by emulation: {found}"


def _choose(requested: str, native: bool, why: str) -> tuple[str, str]:
    """The mode (``"bf16"`` or ``"none"``) for ``requested`` given :func:`bf16_native`'s answer, and the reason."""
    if requested not in AMP_MODES:
        raise ValueError(f"amp={requested!r} is not one of {AMP_MODES}")
    if requested == "auto":
        return ("bf16" if native else "none"), f"auto: {why}"
    if requested == "none":
        return "none", "requested"
    return "bf16", (f"requested; {why}" if native else f"requested, though {why}")


def resolve_amp(requested: str, device: torch.device | str) -> tuple[str, str]:
    """``(mode, reason)``: ``"auto"`` becomes ``"bf16"`` where :func:`bf16_native` is true for ``device`` and
    ``"none"`` (float32) elsewhere; ``"none"`` and ``"bf16"`` are kept (an explicit ``"bf16"`` where it is not
    native says so in the reason, and :func:`announce` warns).

    Raises:
        ValueError: ``requested`` is not one of ``AMP_MODES`` (named).
    """
    return _choose(requested, *bf16_native(device))


def precision_record(requested: str, device: torch.device | str) -> dict:
    """run.json's ``"precision"``: ``{"requested", "resolved", "reason", "bf16_native"}`` for ``requested`` on
    ``device`` (:func:`resolve_amp`, with :func:`bf16_native`'s answer beside it)."""
    native, why = bf16_native(device)
    mode, reason = _choose(requested, native, why)
    return {"requested": requested, "resolved": mode, "reason": reason, "bf16_native": native}


def announce(record: dict, file=None) -> None:
    """Print what a run computes in (to ``file``, default stderr): one line such as ``precision: float32 (auto:
    this CPU computes bfloat16 by emulation: ATen capability AVX2, no AMX/AVX512-BF16)``, and for bfloat16 where
    it is not native one warning line naming the slowdown measured on such a CPU. Callers print it once per run,
    from rank 0 only."""
    file = sys.stderr if file is None else file
    print(f"precision: {_NAMES[record['resolved']]} ({record['reason']})", file=file, flush=True)
    if record["resolved"] == "bf16" and not record["bf16_native"]:
        print("warning: bfloat16 autocast without native bfloat16 support is slow: on a 2-core AMD EPYC (AVX2, no "
              "AMX/AVX512-BF16, torch 2.13) a training step of the tiny preset (batch 16, one thread) took 5.7x as long "
              "as in float32 (1.31 against 0.23 s; docs/runs/train-speed/amd-epyc-avx2.md); float32 is faster here",
              file=file, flush=True)
