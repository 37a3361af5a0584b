"""What a run's floating-point results depend on besides its settings: threads, torch build, CPU, device.

Float rounding differs with the number of intra-op threads, the torch build (BLAS, ISA dispatch) and
the CPU, and one seed's metrics move by several per cent across them. Every card carries
:func:`run_environment`, so a number can be re-made on the same setup.
"""

from __future__ import annotations

import platform
from functools import lru_cache
from typing import Any

__all__ = ["run_environment", "cpu_model"]


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``; ``"unknown"``)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def run_environment(device: Any = None) -> dict[str, Any]:
    """``{"torch_threads", "torch_version", "torch_build", "cpu", "cpu_count", "python", "platform"}``
    (and ``"cuda_device"`` for a CUDA ``device``): plain strings and integers, for cards and checkpoints.

    ``torch_threads`` is ``torch.get_num_threads()`` now: call it where the run computes (after the
    trainer has pinned its threads).
    """
    import os

    import torch

    build = [f"debug={torch.version.debug}"]
    if torch.version.cuda:
        build.append(f"cuda={torch.version.cuda}")
    if getattr(torch.version, "git_version", None):
        build.append(f"git={torch.version.git_version[:12]}")
    try:
        build.append(f"cpu_capability={torch.backends.cpu.get_cpu_capability()}")
    except (AttributeError, RuntimeError):
        pass
    build.append(f"mkldnn={torch.backends.mkldnn.is_available()}")
    env: dict[str, Any] = {
        "torch_threads": int(torch.get_num_threads()),
        "torch_version": str(torch.__version__),
        "torch_build": " ".join(build),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(terse=True),
    }
    if device is not None and str(device).startswith("cuda") and torch.cuda.is_available():
        env["cuda_device"] = torch.cuda.get_device_name(torch.device(device))
    return env
