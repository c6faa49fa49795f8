"""Installed package versions and the CPU, recorded beside results (demo manifests, benchmark runs)."""

import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

#: /proc/cpuinfo flags that select different float kernels in MuJoCo, numpy and torch (vector width, fused
#: multiply-add): two CPUs that differ in one of them may round differently
FLOAT_KERNEL_FLAGS = (
    "sse4_2",
    "avx",
    "f16c",
    "fma",
    "avx2",
    "avx_vnni",
    "avx512f",
    "avx512dq",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)


def installed_versions(distributions: Iterable[str]) -> dict[str, str]:
    """Each distribution's installed version (``"not installed"`` where it is missing), keyed by its name."""
    versions = {}
    for name in distributions:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU as far as float results depend on it, e.g. ``"AMD EPYC (AuthenticAMD family 25 model 1; avx avx2 fma)"``.

    On Linux it is read from ``/proc/cpuinfo`` (first processor): the model name, the vendor, family and model numbers
    (a virtual machine may report only a generic model name), and the :data:`FLOAT_KERNEL_FLAGS` it has. Elsewhere it
    is ``platform.processor()`` (or ``platform.machine()``) with the operating system. Two machines with the same
    string and the same package versions are expected to replay a recorded episode bit for bit.

    :param cpuinfo: text in the format of ``/proc/cpuinfo`` (default: the file itself, where it exists)
    """
    if cpuinfo is None:
        path = Path("/proc/cpuinfo")
        cpuinfo = path.read_text(errors="replace") if path.is_file() else ""
    fields: dict[str, str] = {}
    for line in cpuinfo.split("\n\n")[0].splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    if "model name" not in fields:
        name = platform.processor() or platform.machine() or "unknown CPU"
        return f"{name} ({platform.system() or 'unknown OS'})"
    ids = " ".join(f"{label} {fields[key]}" for key, label in (("cpu family", "family"), ("model", "model")) if key in fields)
    ident = " ".join(part for part in (fields.get("vendor_id", ""), ids) if part)
    flags = set(fields.get("flags", "").split())
    kernel_flags = " ".join(sorted(flag for flag in FLOAT_KERNEL_FLAGS if flag in flags))
    return f"{fields['model name']} ({ident}; {kernel_flags or 'no vector flags'})"
