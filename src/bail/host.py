"""The machine as far as a computation's bits depend on it. XLA compiles for the host's vector
instruction set and may split a CPU reduction over the cores the process may use, so a run, a fit
or a collection is deterministic for its seed on the same CPU and number of cores, not across
machines (docs/reliability.md: the same collection on an Intel Xeon with AVX-512 and on an AMD
EPYC without it differ from the first evaluation on)."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

# The extensions XLA's CPU code generation chooses between on x86-64.
ISA = ("sse4_2", "avx", "avx2", "fma", "avx512f")


def cores() -> int:
    """The number of cores this process may run on (its affinity, not the machine's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def host() -> dict[str, object]:
    """The processor's model name, which of ISA it has (None where /proc/cpuinfo is not there to
    say), the architecture and the cores: what config.json and the envelope cache's key record."""
    fields: dict[str, str] = {}
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        first = cpuinfo.read_text().split("\n\n")[0]  # the first processor's block
        fields = {k.strip(): v.strip() for k, _, v in (line.partition(":") for line in first.splitlines())}
    # platform.processor() may start a subprocess (uname -p): only where /proc/cpuinfo does not say
    name = fields.get("model name") or platform.processor() or None
    flags = [f for f in ISA if f in fields["flags"].split()] if "flags" in fields else None
    return {"cpu": name, "isa": flags, "machine": platform.machine(), "cores": cores()}


def versions() -> dict[str, Any]:
    """What decides a run's numbers besides its settings and data: the versions of Python, bail
    and the libraries it computes with, JAX's devices and the host (:func:`host`: a run is
    deterministic for its seed on the same CPU and number of cores)."""
    from importlib import metadata

    import jax

    import bail

    def version(package: str) -> str | None:
        try:
            return metadata.version(package)
        except metadata.PackageNotFoundError:
            return None
    return {"python": platform.python_version(), "bail": bail.__version__,
            **{p: version(p) for p in ("jax", "jaxlib", "numpy", "gymnasium", "mujoco")},
            "devices": [str(d) for d in jax.devices()], **host()}
