"""Scaling with scene size: one pedestrian crowd of 10 … 10,000 agents, PnS alone and GATraj+PnS.

    python -m benchmarks.scaling                 # default run (~5 min on 2 shared cores)
    python -m benchmarks.scaling --smoke         # seconds

The scene: ``N`` random walkers in one square of side ``sqrt(N / density)`` at a crowd density of
**0.5 person / m²** (``--density``), 20-step tracks at 2.5 Hz (8 observed + 12 future, ETH/UCY's
rate): each walker starts at a uniform position with a random heading and a speed drawn from
N(1.3, 0.2²) m/s, and its heading and speed then perform a random walk (σ = 0.15 rad, 0.05 m/s per
step). Candidate pairs are GATraj's neighbourhood graph (``pns_backbones.common.neighbors.box_graph``,
10 m L∞ box at the last observed step), so the cost grows with the number of pairs, which grows
slightly faster than ``N`` here (fewer agents sit near the border in a bigger square).

Measured (inference, ``torch.inference_mode()``, observed steps only):

- **PnS module alone**: ``PnSModule(64, 12)`` with the default config on the graph's pairs, with
  random encodings ``h`` [N, 64] and successor tokens [N, 7, 64] and the walkers' real traces
  (what the GATraj adapter hands it);
- **GATraj+PnS** and, for reference, plain **GATraj** on the same scene (interleaved).

Time: median of the repeats after a warm-up at the smaller sizes (headline thread setting: 5
repeats of the module and 3 of the models, at 10,000 agents 3 and 2; the other setting 3/2 and
1/1 to bound the run time); every timed call is also a memory sample. Memory: the process's resident
high-water mark during a call (reset before it, ``benchmarks.common.PeakMemory``): ``peak_mb``
absolute (includes the ~0.4 GB of torch itself and the inputs) and ``delta_mb`` over what was
resident before the call. A ``--memory-limit-gb`` address-space limit (default 12) protects the
shared machine; a size that exceeds it is reported as ``oom``.
"""

from __future__ import annotations

import math
import resource
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

OBS_LEN, PRED_LEN, DT = 8, 12, 0.4
TARGET_RATIO, TARGET_MB = 12.0, 4096.0
HEADLINE_THREADS = 1


def crowd(n: int, density: float = 0.5, seed: int = 0, steps: int = OBS_LEN + PRED_LEN) -> torch.Tensor:
    """``[n, steps, 2]`` random-walker tracks (metres) in a square at ``density`` persons / m²."""
    g = torch.Generator().manual_seed(seed)
    side = math.sqrt(n / density)
    start = torch.rand(n, 2, generator=g) * side
    heading = torch.rand(n, 1, generator=g) * 2 * math.pi + (torch.randn(n, steps, generator=g) * 0.15).cumsum(1)
    speed = (1.3 + 0.2 * torch.randn(n, 1, generator=g) + (0.05 * torch.randn(n, steps, generator=g)).cumsum(1))
    speed = speed.clamp(0.0, 2.5)
    vel = torch.stack([torch.cos(heading), torch.sin(heading)], -1) * speed[..., None] * DT
    pos = start[:, None] + vel.cumsum(1) - vel[:, :1]
    return pos


def pns_inputs(pos: torch.Tensor, seed: int = 0):
    """What the GATraj adapter would hand PnS for this scene (random encodings, real geometry)."""
    from pns_backbones.common.neighbors import box_graph

    from pns_plugin import CandidateEdges, PnSInputs

    n = pos.shape[0]
    obs = pos[:, :OBS_LEN].contiguous()
    t0 = time.perf_counter()
    edge_index = box_graph(obs[:, -1], None, 10.0)
    graph_s = time.perf_counter() - t0
    g = torch.Generator().manual_seed(seed + 1)
    h = torch.randn(n, 64, generator=g)
    tokens = torch.randn(n, OBS_LEN - 1, 64, generator=g)
    edges = CandidateEdges(edge_index[1], edge_index[0], n, n)
    return PnSInputs(successor=h, candidates=h, edges=edges, successor_trace=obs, candidate_trace=obs,
                     successor_tokens=tokens), graph_s


def _oom(exc: BaseException) -> bool:
    text = str(exc).lower()
    return isinstance(exc, MemoryError) or "can't allocate memory" in text or "out of memory" in text


def timed_with_memory(fn, repeats: int, device) -> dict[str, Any]:
    """``repeats`` calls; every call is one time sample and one peak-memory sample."""
    times, mems = [], []
    with torch.inference_mode():
        for _ in range(repeats):
            with common.PeakMemory(device) as pm:
                common.sync(device)
                t0 = time.perf_counter()
                fn()
                common.sync(device)
                times.append(time.perf_counter() - t0)
            mems.append(pm.result)
    return {"time": common.summarize(times), "peak_mb": max(m["peak_mb"] for m in mems),
            "delta_mb": max(m["delta_mb"] for m in mems), "memory_method": mems[0]["method"]}


def run_size(n: int, args, device, warm: bool) -> dict[str, Any]:
    from pns_backbones.gatraj import GATraj

    import pns_plugin
    from pns_plugin import PnSModule
    from pns_plugin.data.types import SceneBatch

    pos = crowd(n, args.density, args.seed)
    inputs, graph_s = pns_inputs(pos, args.seed)
    inputs.edges = inputs.edges.to(device)
    for name in ("successor", "successor_trace", "successor_tokens"):
        setattr(inputs, name, getattr(inputs, name).to(device))
    inputs.candidates, inputs.candidate_trace = inputs.successor, inputs.successor_trace
    e = inputs.edges.num_edges
    big = n >= 5000
    out: dict[str, Any] = {"agents": n, "pairs": e, "pairs_per_agent": e / n,
                           "side_m": math.sqrt(n / args.density), "graph_build_ms": graph_s * 1e3}
    torch.manual_seed(args.seed)
    module = PnSModule(64, PRED_LEN).to(device).eval()
    reps = args.module_repeats_big if big else args.module_repeats
    try:
        if warm:
            with torch.inference_mode():
                module(inputs)
        res = timed_with_memory(lambda: module(inputs), reps, device)
        res["us_per_pair"] = res["time"]["median_ms"] * 1e3 / max(e, 1)
        out["pns_module"] = res
    except RuntimeError as exc:
        if not _oom(exc):
            raise
        out["pns_module"] = {"oom": True, "error": str(exc)[:200]}
    inputs = None  # free the module's inputs before the models run
    if args.skip_models:
        return out
    batch = SceneBatch(pos[:, :OBS_LEN].contiguous(), torch.zeros(n, dtype=torch.long), 1, OBS_LEN).to(device)
    models = {}
    for name, pns in (("GATraj", False), ("GATraj+PnS", True)):
        torch.manual_seed(args.seed)
        m = GATraj()
        if pns:
            pns_plugin.attach(m)
        models[name] = m.to(device).eval()
    reps = args.model_repeats_big if big else args.model_repeats
    try:
        if warm:
            with torch.inference_mode():
                for m in models.values():
                    m(batch)
        samples: dict[str, list] = {k: [] for k in models}
        for r in range(reps):  # interleaved, rotating
            names = list(models)[r % 2:] + list(models)[: r % 2]
            for name in names:
                samples[name].append(timed_with_memory(lambda m=models[name]: m(batch), 1, device))
        for name, s in samples.items():
            times = [x["time"]["median_ms"] / 1e3 for x in s]
            out[name] = {"time": common.summarize(times), "peak_mb": max(x["peak_mb"] for x in s),
                         "delta_mb": max(x["delta_mb"] for x in s), "memory_method": s[0]["memory_method"]}
    except RuntimeError as exc:
        if not _oom(exc):
            raise
        out["models_oom"] = str(exc)[:200]
    return out


def check_targets(results: dict) -> list[dict]:
    targets = []
    for threads, res in results.items():
        sizes = {r["agents"]: r for r in res}
        if 1000 not in sizes or 10000 not in sizes:
            continue
        small, large = sizes[1000], sizes[10000]
        for part in ("pns_module", "GATraj+PnS"):
            a, b = small.get(part, {}), large.get(part, {})
            if "time" in a and "time" in b:
                v = b["time"]["median_ms"] / a["time"]["median_ms"]
                targets.append({"target": f"{part}: time(10,000) / time(1,000)", "threads": threads,
                                "threshold": f"<= {TARGET_RATIO:g}", "value": v, "met": v <= TARGET_RATIO,
                                "pairs_ratio": large["pairs"] / small["pairs"]})
            elif b.get("oom") or large.get("models_oom"):
                targets.append({"target": f"{part}: time(10,000) / time(1,000)", "threads": threads,
                                "threshold": f"<= {TARGET_RATIO:g}", "value": None, "met": False, "note": "oom"})
        for part in ("pns_module", "GATraj+PnS"):
            b = large.get(part, {})
            if "peak_mb" in b:
                targets.append({"target": f"{part}: peak memory at 10,000 agents (process, MB)", "threads": threads,
                                "threshold": f"<= {TARGET_MB:g}", "value": b["peak_mb"],
                                "met": b["peak_mb"] <= TARGET_MB, "delta_mb": b["delta_mb"]})
    return targets


def markdown(payload: dict) -> str:
    cfg = payload["config"]
    lines = ["# Scaling with scene size (one crowd scene, inference)", "", common.env_markdown(payload["environment"]),
             f"- scene: random walkers at {cfg['density']} person/m², 8 observed steps (+12 future not used), "
             "pairs = `box_graph` 10 m L∞ neighbourhood", f"- headline: `threads={payload['headline_threads']}`", ""]
    for threads, res in payload["results"].items():
        lines += [f"## {threads}", ""]
        rows = []
        for r in res:
            row: list[Any] = [r["agents"], r["pairs"], r["pairs_per_agent"]]
            for part in ("pns_module", "GATraj", "GATraj+PnS"):
                x = r.get(part, {})
                if "time" in x:
                    row += [x["time"]["median_ms"], x["peak_mb"], x["delta_mb"]]
                else:
                    row += ["oom" if x.get("oom") or r.get("models_oom") else "–"] * 3
            rows.append(row)
        lines.append(common.md_table(
            ["agents", "pairs", "pairs/agent", "PnS ms", "PnS peak MB", "PnS Δ MB", "GATraj ms", "GATraj peak MB",
             "GATraj Δ MB", "GATraj+PnS ms", "GATraj+PnS peak MB", "GATraj+PnS Δ MB"], rows, digits=1))
        lines.append("")
    lines += ["## Targets", ""]
    lines.append(common.md_table(
        ["target", "threads", "threshold", "value", "met", "note"],
        [[t["target"], str(t["threads"]), t["threshold"], t["value"] if t["value"] is not None else "–",
          "yes" if t["met"] else "**no**",
          t.get("note") or (f"pairs ratio {t['pairs_ratio']:.2f}" if "pairs_ratio" in t else
                            f"Δ {t['delta_mb']:.0f} MB" if "delta_mb" in t else "")]
         for t in payload["targets"]], digits=2))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--sizes", default=None, help="comma-separated agent counts (default 10,100,1000,10000)")
    p.add_argument("--density", type=float, default=0.5, help="persons per m² (default 0.5)")
    p.add_argument("--module-repeats", type=int, default=5)
    p.add_argument("--module-repeats-big", type=int, default=3, help="repeats at >= 5,000 agents")
    p.add_argument("--model-repeats", type=int, default=3)
    p.add_argument("--model-repeats-big", type=int, default=2, help="repeats at >= 5,000 agents")
    p.add_argument("--skip-models", action="store_true", help="PnS module only")
    p.add_argument("--memory-limit-gb", type=float, default=12.0, help="address-space limit (CPU; 0 = none)")
    p.add_argument("--name", default="scaling")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if args.smoke:
        sizes = [10, 100]
        args.module_repeats = args.model_repeats = 2
    else:
        sizes = [int(x) for x in args.sizes.split(",")] if args.sizes else [10, 100, 1000, 10000]
    if args.memory_limit_gb and device.type == "cpu":
        limit = int(args.memory_limit_gb * 2**30)
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        if hard == resource.RLIM_INFINITY or hard >= limit:
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    t_start = time.perf_counter()
    results, envs = {}, []
    full = (args.module_repeats, args.module_repeats_big, args.model_repeats, args.model_repeats_big)
    for threads in common.thread_settings(args.threads, args.smoke):
        common.set_threads(threads)
        envs.append(common.environment(device))
        key = f"threads={threads}"
        results[key] = []
        if threads != HEADLINE_THREADS and not args.smoke:  # the other setting: fewer repeats (time budget)
            args.module_repeats, args.module_repeats_big, args.model_repeats, args.model_repeats_big = 3, 1, 2, 1
        else:
            args.module_repeats, args.module_repeats_big, args.model_repeats, args.model_repeats_big = full
        print(f"[scaling] {key}", flush=True)
        for i, n in enumerate(sizes):
            r = run_size(n, args, device, warm=n < 5000 or i == 0)
            results[key].append(r)
            msg = f"  N={n}: pairs {r['pairs']}"
            for part in ("pns_module", "GATraj", "GATraj+PnS"):
                if "time" in r.get(part, {}):
                    msg += f"  {part} {r[part]['time']['median_ms']:.1f} ms / {r[part]['peak_mb']:.0f} MB"
            print(msg, flush=True)
    common.set_threads(common.DEFAULT_THREADS)
    from pns_plugin import PnSConfig

    payload = {
        "benchmark": "scaling",
        "headline_threads": HEADLINE_THREADS,
        "environment": envs,
        "config": {"sizes": sizes, "density": args.density, "obs_len": OBS_LEN, "dt": DT, "box_half_width_m": 10.0,
                   "repeats_headline (module, module_big, model, model_big)": full,
                   "repeats_other_threads": (3, 1, 2, 1),
                   "memory_limit_gb": args.memory_limit_gb, "pns_config": PnSConfig().to_dict(), "smoke": args.smoke},
        "results": results,
        "wall_time_s": time.perf_counter() - t_start,
    }
    payload["targets"] = check_targets(results)
    payload["files"] = common.write_results(args.name, payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


if __name__ == "__main__":
    main()
