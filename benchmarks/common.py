"""Shared benchmark machinery: timing, peak memory, the environment card and result files.

Timing rules (every benchmark follows them):

- warm-up calls first, then repeated calls; the reported figure is the **median** (plus min and
  quartiles) of the repeats;
- models compared side by side are **interleaved** (A B A B …, the starting model rotating every
  round) so that drift and bursts of load on a shared machine hit all of them alike;
- inference runs under ``torch.inference_mode()`` and, on CUDA, every timed call is bracketed by
  ``torch.cuda.synchronize()``;
- peak memory: on CUDA ``torch.cuda.max_memory_allocated`` (reset before the call); on CPU the
  process's resident high-water mark ``VmHWM`` (reset through ``/proc/self/clear_refs`` before the
  call, Linux, after ``malloc_trim`` hands freed heap memory back), falling back to
  ``resource.getrusage`` (not resettable) elsewhere. ``tracemalloc``
  is reported too but only sees Python-level allocations, not tensor storage.

Results: ``write_results`` writes ``<name>.json`` (numbers + environment card) and ``<name>.md``
(tables) under ``benchmarks/results/`` unless told otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "RESULTS_DIR", "REPO_ROOT", "DEFAULT_THREADS", "base_parser", "thread_settings", "set_threads", "sync",
    "environment", "summarize", "interleaved", "ratio", "PeakMemory", "measure_peak", "write_results",
    "md_table", "fmt", "data_root", "count_parameters", "Stopwatch",
]

REPO_ROOT = Path(__file__).resolve().parent.parent
RESULTS_DIR = REPO_ROOT / "benchmarks" / "results"
#: torch's intra-op thread count when this module was imported (before any benchmark changes it).
DEFAULT_THREADS = torch.get_num_threads()


# ----------------------------------------------------------------------------------------- CLI
def base_parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--smoke", action="store_true", help="tiny sizes and few repeats (seconds); for the tests")
    p.add_argument("--threads", type=str, default=None,
                   help=f"comma-separated intra-op thread counts to measure (default: 1,{DEFAULT_THREADS})")
    p.add_argument("--out", type=Path, default=RESULTS_DIR, help="folder for the .json/.md results")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    p.add_argument("--data-root", default=None, help="datasets folder (default: $PNS_DATA_ROOT)")
    p.add_argument("--seed", type=int, default=0)
    return p


def thread_settings(arg: str | None, smoke: bool = False) -> list[int]:
    """``"1,2"`` → ``[1, 2]``; default: 1 and torch's default (just 1 in smoke mode)."""
    if arg:
        return [int(x) for x in arg.split(",") if x.strip()]
    if smoke:
        return [1]
    return sorted({1, DEFAULT_THREADS})


def set_threads(n: int) -> int:
    torch.set_num_threads(int(n))
    return torch.get_num_threads()


def data_root(arg: str | None) -> str | None:
    return arg or os.environ.get("PNS_DATA_ROOT")


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ----------------------------------------------------------------------------------------- timing
def sync(device: torch.device | str | None) -> None:
    """Wait for queued kernels (CUDA) so that wall-clock timings cover the work itself."""
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(torch.device(device))


def summarize(seconds: Sequence[float]) -> dict[str, float]:
    """Milliseconds: median, min, quartiles, mean, and the number of samples."""
    ms = sorted(1e3 * s for s in seconds)
    if not ms:
        return {"median_ms": float("nan"), "min_ms": float("nan"), "q1_ms": float("nan"), "q3_ms": float("nan"),
                "mean_ms": float("nan"), "n": 0}
    q = statistics.quantiles(ms, n=4, method="inclusive") if len(ms) > 1 else [ms[0]] * 3
    return {"median_ms": statistics.median(ms), "min_ms": ms[0], "q1_ms": q[0], "q3_ms": q[2],
            "mean_ms": statistics.fmean(ms), "n": len(ms)}


def interleaved(
    fns: dict[str, Callable[[], Any]],
    *,
    device: torch.device | str = "cpu",
    warmup: int = 2,
    min_repeats: int = 5,
    max_repeats: int = 50,
    budget_s: float = 10.0,
    inference: bool = True,
    cpu_out: dict[str, list[float]] | None = None,
) -> dict[str, list[float]]:
    """Time every callable of ``fns`` in interleaved rounds; wall-clock seconds per call for each name.

    Each round calls every function once; the order rotates from round to round (ABC, BCA, CAB…).
    Rounds continue until ``max_repeats``, or until ``budget_s`` is spent once ``min_repeats``
    rounds are done. ``inference`` wraps everything in ``torch.inference_mode()``. When ``cpu_out``
    is given it receives the process CPU time (``time.process_time``, all threads) of every call:
    less sensitive than wall time to other processes on a shared machine.
    """
    names = list(fns)
    times: dict[str, list[float]] = {n: [] for n in names}
    cpu: dict[str, list[float]] = {n: [] for n in names}
    ctx = torch.inference_mode() if inference else contextlib.nullcontext()
    with ctx:
        for _ in range(warmup):
            for n in names:
                fns[n]()
        sync(device)
        start = time.perf_counter()
        for r in range(max_repeats):
            order = names[r % len(names):] + names[: r % len(names)]
            for n in order:
                sync(device)
                c0, t0 = time.process_time(), time.perf_counter()
                fns[n]()
                sync(device)
                times[n].append(time.perf_counter() - t0)
                cpu[n].append(time.process_time() - c0)
            if r + 1 >= min_repeats and time.perf_counter() - start > budget_s:
                break
    if cpu_out is not None:
        cpu_out.update(cpu)
    return times


def ratio(num: Sequence[float], den: Sequence[float]) -> dict[str, float]:
    """``num / den``: ratio of the medians, and the median of the per-round (paired) ratios."""
    rom = statistics.median(num) / statistics.median(den)
    paired = statistics.median(a / b for a, b in zip(num, den))
    return {"ratio_of_medians": rom, "paired_median_ratio": paired}


class Stopwatch:
    """Accumulates wall time of a code region (``with sw: ...``), synchronising CUDA around it."""

    def __init__(self, device: torch.device | str | None = None) -> None:
        self.device, self.total, self.count = device, 0.0, 0
        self._t0 = 0.0

    def __enter__(self) -> Stopwatch:
        sync(self.device)
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        sync(self.device)
        self.total += time.perf_counter() - self._t0
        self.count += 1

    def reset(self) -> None:
        self.total, self.count = 0.0, 0


# ----------------------------------------------------------------------------------------- memory
def _status_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def release_free_memory() -> None:
    """Hand freed heap memory back to the OS (glibc ``malloc_trim``), so that the resident size
    before a measured region reflects live data only; a no-op where unavailable."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class PeakMemory:
    """Peak memory of a code region (``with PeakMemory(device) as pm: ...; pm.result``).

    ``result`` holds ``peak_mb`` (the figure to compare with a budget: the process's resident peak
    on CPU, allocated tensor memory on CUDA), ``delta_mb`` (peak minus what was resident / allocated
    before the region), ``method``, and ``tracemalloc_peak_mb`` (Python objects only).
    """

    def __init__(self, device: torch.device | str = "cpu", trace_python: bool = False) -> None:
        self.device = torch.device(device)
        self.trace_python = trace_python
        self.result: dict[str, Any] = {}

    def __enter__(self) -> PeakMemory:
        if self.trace_python:
            tracemalloc.start()
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self._before = torch.cuda.memory_allocated(self.device)
            self._method = "torch.cuda.max_memory_allocated"
        else:
            release_free_memory()
            self._before = (_status_kib("VmRSS") or 0) * 1024
            if _reset_hwm() and _status_kib("VmHWM") is not None:
                self._method = "VmHWM (reset via /proc/self/clear_refs)"
            else:
                self._method = "ru_maxrss (process lifetime peak, not resettable)"
        return self

    def __exit__(self, *exc) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            peak = torch.cuda.max_memory_allocated(self.device)
        elif self._method.startswith("VmHWM"):
            peak = (_status_kib("VmHWM") or 0) * 1024
        else:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * (1 if sys.platform == "darwin" else 1024)
        self.result = {"peak_mb": peak / 2**20, "delta_mb": (peak - self._before) / 2**20, "method": self._method}
        if self.trace_python:
            _, py_peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            self.result["tracemalloc_peak_mb"] = py_peak / 2**20


def measure_peak(fn: Callable[[], Any], device: torch.device | str = "cpu", inference: bool = True) -> dict[str, Any]:
    """Peak memory of one call of ``fn`` (see :class:`PeakMemory`)."""
    ctx = torch.inference_mode() if inference else contextlib.nullcontext()
    with ctx, PeakMemory(device) as pm:
        fn()
    return pm.result


# ----------------------------------------------------------------------------------------- environment
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def environment(device: torch.device | str = "cpu") -> dict[str, Any]:
    """The environment card stored with every result (read-only git queries)."""
    device = torch.device(device)
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    card: dict[str, Any] = {
        "timestamp_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "torch_default_threads": DEFAULT_THREADS,
        "mkldnn": torch.backends.mkldnn.is_available(),
        "device": str(device),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty_files": dirty.splitlines() if dirty else [],
        "command": " ".join([Path(sys.executable).name, "-m", _module_name(), *sys.argv[1:]]),
    }
    if hasattr(os, "getloadavg"):
        card["load_average_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    if device.type == "cuda":
        card["cuda_device"] = torch.cuda.get_device_name(device)
        card["cuda_version"] = torch.version.cuda
    return card


def _module_name() -> str:
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return spec.name if spec is not None and spec.name else Path(sys.argv[0]).stem


# ----------------------------------------------------------------------------------------- output
def fmt(x: Any, digits: int = 2) -> str:
    if isinstance(x, bool) or x is None:
        return str(x)
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        if math.isnan(x):
            return "–"
        return f"{x:,.{digits}f}"
    return str(x)


def md_table(headers: Sequence[str], rows: Iterable[Sequence[Any]], digits: int = 2) -> str:
    rows = [[fmt(c, digits) if not isinstance(c, str) else c for c in r] for r in rows]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and (math.isnan(obj) or math.isinf(obj)):
        return None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    return obj


def write_results(name: str, payload: dict[str, Any], markdown: str, out_dir: Path | str = RESULTS_DIR) -> dict:
    """Write ``<out_dir>/<name>.json`` and ``<out_dir>/<name>.md``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / f"{name}.json", out / f"{name}.md"
    json_path.write_text(json.dumps(_jsonable(payload), indent=2) + "\n")
    md_path.write_text(markdown.rstrip() + "\n")
    return {"json": str(json_path), "md": str(md_path)}


def env_markdown(envs: dict[str, Any] | list[dict[str, Any]]) -> str:
    env = envs[0] if isinstance(envs, list) else envs
    keys = ("timestamp_utc", "torch", "cpu_model", "cpu_count", "torch_default_threads", "device", "git_commit",
            "load_average_1_5_15", "command")
    lines = [f"- {k}: `{env.get(k)}`" for k in keys if k in env]
    if env.get("git_dirty_files"):
        files = ", ".join("`" + f.split()[-1] + "`" for f in env["git_dirty_files"])
        lines.append(f"- uncommitted changes in: {files}")
    return "\n".join(lines)
