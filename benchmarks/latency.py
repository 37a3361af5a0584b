"""Inference latency, warm, side by side: GATraj vs GATraj+PnS and the four LAformer configurations.

    python -m benchmarks.latency                 # default run (~4-5 min on 2 shared cores)
    python -m benchmarks.latency --smoke         # seconds; what the smoke test runs

Data (real): GATraj gets ``B`` scenes (observation windows) of the ETH/UCY zara2 *test* split
(GATraj protocol), drawn with a seeded permutation, observed steps only (pure inference: no ground
truth, so neither model computes a loss or labels). LAformer gets ``B`` Argoverse 2 samples from
:func:`pns_plugin.data.vehicle.argoverse2.multi_target_samples` (74 target windows with their HD-map lanes,
10 Hz, 20 observed + 30 future steps; for ``B > 74`` the seeded permutation repeats). LAformer's
forward always computes its loss from the batch's future, so all four LAformer variants do (and
the +PnS ones build their predecessor labels too): like for like.

Models: default GATraj (D = 64) and LAformer (D = 64, 5 modes), PnS with the default ``PnSConfig``
(K = 2, 4 heads), all in ``eval()`` under ``torch.inference_mode()``. At B = 12 and 32 (the overhead
targets) the base and +PnS models of each family are also timed ``torch.compile``'d (inductor; they
compile in the warm-up), interleaved with the eager ones; an overhead target is judged on the better of
the eager and the compiled ratio (the file says which). The models of one family are
timed in interleaved rounds at each batch size (see :mod:`benchmarks.common`); ratios are reported
as ratio of medians and as the median of per-round ratios. A separate, untimed pass measures the
time spent inside ``model.pns`` (forward pre/post hooks) to split PnS's overhead into the module
itself and the adapter/attach glue.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

PAPER_PARAMS_LAFORMER_PNS = 377_000
PAPER_SPEEDUP = {12: 82 / 22, 32: 215 / 95}  # LAformer+HD / LAformer+PnS, appendix Table 9 (3.7x, 2.3x)
TARGET_OVERHEAD = 1.10
HEADLINE_THREADS = 1
#: batch sizes at which the compiled models are timed too (the overhead targets' sizes)
COMPILED_BATCHES = (12, 32)
#: models of each family that are also timed compiled
COMPILED_NAMES = {"gatraj": ("GATraj", "GATraj+PnS"), "laformer": ("LAformer", "LAformer+PnS")}
#: Targets are judged on the median of the per-round ratios (the two models of a ratio run back to
#: back in every round, so a burst of load on the shared machine hits both); ratios of medians are
#: reported alongside.
TARGET_STAT = "paired_median_ratio"


# ----------------------------------------------------------------------------------------- data
def gatraj_batches(root: str | None, sizes: list[int], seed: int, with_future: bool = False) -> dict[int, Any]:
    from pns_plugin.data.pedestrian.eth_ucy import SceneDataset, collate_scenes, load_eth_ucy
    from pns_plugin.data.types import SceneBatch

    windows = load_eth_ucy("zara2", "test", "gatraj", root, progress=False)
    ds = SceneDataset(windows, name="eth_ucy/zara2/test")
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(seed)).tolist()
    out = {}
    for b in sizes:
        batch = collate_scenes([ds[order[i % len(order)]] for i in range(b)], obs_len=ds.obs_len)
        if not with_future:
            batch = SceneBatch(batch.positions[:, : batch.obs_len].contiguous(), batch.batch, batch.num_scenes,
                               batch.obs_len, batch.scene_ids)
        out[b] = batch
    return out


def laformer_batches(root: str | None, sizes: list[int], seed: int) -> tuple[dict[int, Any], int]:
    from pns_plugin.data.roots import resolve_data_root
    from pns_plugin.data.vehicle.argoverse2 import DATASET_DIR, multi_target_samples
    from pns_plugin.data.vehicle.dataset import collate_vehicle

    samples = []
    for parquet in sorted((resolve_data_root(root) / DATASET_DIR).glob("*/scenario_*.parquet")):
        samples += multi_target_samples(parquet.parent)
    order = torch.randperm(len(samples), generator=torch.Generator().manual_seed(seed)).tolist()
    return {b: collate_vehicle([samples[order[i % len(order)]] for i in range(b)]) for b in sizes}, len(samples)


def gatraj_pairs(batch) -> int:
    from pns_backbones.common.neighbors import box_graph

    return int(box_graph(batch.current, batch.batch, 10.0).shape[1])


# ----------------------------------------------------------------------------------------- models
def build_gatraj(seed: int) -> dict[str, torch.nn.Module]:
    from pns_backbones.gatraj import GATraj

    import pns_plugin

    models = {}
    for name, pns in (("GATraj", False), ("GATraj+PnS", True)):
        torch.manual_seed(seed)
        m = GATraj()
        if pns:
            pns_plugin.attach(m)
        models[name] = m.eval()
    return models


def build_laformer(seed: int) -> dict[str, torch.nn.Module]:
    from pns_backbones.laformer import LAformer

    import pns_plugin

    models = {}
    for name, use_map, pns in (("LAformer", False, False), ("LAformer+PnS", False, True),
                               ("LAformer+HD", True, False), ("LAformer+HD+PnS", True, True)):
        torch.manual_seed(seed)
        m = LAformer(hidden_dim=64, num_modes=5, obs_len=20, pred_len=30, use_map=use_map)
        if pns:
            pns_plugin.attach(m)
        models[name] = m.eval()
    return models


def pns_module_time(model: torch.nn.Module, batch, device, calls: int = 3) -> float:
    """Median ms spent inside ``model.pns`` per forward (hooks; untimed pass)."""
    spans: list[float] = []
    t0 = [0.0]

    def pre(_m, _a):
        common.sync(device)
        t0[0] = time.perf_counter()

    def post(_m, _a, _o):
        common.sync(device)
        spans.append(time.perf_counter() - t0[0])

    h1, h2 = model.pns.register_forward_pre_hook(pre), model.pns.register_forward_hook(post)
    try:
        with torch.inference_mode():
            for _ in range(calls):
                model(batch)
    finally:
        h1.remove()
        h2.remove()
    return common.summarize(spans)["median_ms"]


def stage_breakdown(model: torch.nn.Module, batch, device, calls: int = 5) -> dict[str, float]:
    """Median ms per forward inside each PnS stage (untimed pass, wrappers around the stages).

    ``pns_module`` is the whole ``model.pns`` call; ``other`` is what the listed stages leave of it
    (inputs check, pair layout, softmax, top-K, loss, accuracy).
    """
    import pns_plugin.core.module as pns_module_mod

    pns = model.pns
    spans: dict[str, list[float]] = {}

    def wrap(name, fn):
        def timed(*args, **kwargs):
            common.sync(device)
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            common.sync(device)
            spans.setdefault(name, []).append(time.perf_counter() - t0)
            return out
        return timed

    targets = [(pns, "forward", "pns_module"), (pns.tracer, "edge_logits", "tracer"),
               (pns.aggregator, "forward", "aggregator"), (pns.fusion, "forward", "fusion")]
    if getattr(pns, "trace_encoder", None) is not None:
        targets.append((pns.trace_encoder, "forward", "trace_encoder"))
    for obj, attr, name in targets:
        object.__setattr__(obj, attr, wrap(name, getattr(obj, attr)))
    original_labels = pns_module_mod.predecessor_labels
    pns_module_mod.predecessor_labels = wrap("labels", original_labels)
    try:
        with torch.inference_mode():
            for _ in range(calls):
                model(batch)
    finally:
        pns_module_mod.predecessor_labels = original_labels
        for obj, attr, _ in targets:
            obj.__dict__.pop(attr, None)
    out = {k: common.summarize(v)["median_ms"] for k, v in spans.items()}
    out["other"] = out["pns_module"] - sum(v for k, v in out.items() if k != "pns_module")
    return out


def top_ops(model: torch.nn.Module, batch, calls: int = 10, rows: int = 12) -> list[dict[str, Any]]:
    """torch.profiler: the top operators (self CPU) inside ``model.pns``, per forward."""
    from torch.profiler import ProfilerActivity, profile

    inputs = {}
    handle = model.pns.register_forward_pre_hook(lambda _m, a: inputs.setdefault("x", a[0]))
    with torch.inference_mode():
        model(batch)
    handle.remove()
    x = inputs["x"]
    with torch.inference_mode():
        model.pns(x)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(calls):
                model.pns(x)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]
    return [{"op": e.key, "self_cpu_ms": e.self_cpu_time_total / 1e3 / calls, "calls": e.count / calls}
            for e in events]


# ----------------------------------------------------------------------------------------- run
def compiled_models(models: dict[str, torch.nn.Module], names: tuple[str, ...]) -> dict[str, torch.nn.Module]:
    """``torch.compile`` of the named models (inductor; they compile on their first calls, the warm-up)."""
    return {f"{n} compiled": torch.compile(models[n]) for n in names if n in models}


def run_family(models, batches, device, budget, min_repeats, max_repeats, warmup, pairs_of=None,
               profile: bool = False, compiled: dict | None = None) -> dict:
    out = {}
    for b, batch in batches.items():
        batch = batch.to(device)
        fns = {name: (lambda m=m, x=batch: m(x)) for name, m in models.items()}
        with_compiled = bool(compiled) and b in COMPILED_BATCHES
        if with_compiled:  # a new batch size recompiles (then with dynamic shapes): more warm-up calls
            fns.update({name: (lambda m=m, x=batch: m(x)) for name, m in compiled.items()})
        cpu: dict[str, list[float]] = {}
        times = common.interleaved(fns, device=device, warmup=warmup + (2 if with_compiled else 0),
                                   min_repeats=min_repeats, max_repeats=max_repeats,
                                   budget_s=budget * (2 if with_compiled else 1), cpu_out=cpu)
        cell: dict[str, Any] = {"models": {n: common.summarize(t) for n, t in times.items()},
                                "cpu_time": {n: common.summarize(t) for n, t in cpu.items()}}
        names = list(models)
        base = names[0]
        pairs = [(f"{n} / {base}", n, base) for n in names[1:]]
        if "LAformer+HD" in times:
            pairs += [("LAformer+HD+PnS / LAformer+HD", "LAformer+HD+PnS", "LAformer+HD"),
                      ("LAformer+HD / LAformer+PnS", "LAformer+HD", "LAformer+PnS")]
        if with_compiled:
            cnames = list(compiled)
            pairs += [(f"{cnames[1]} / {cnames[0]}", cnames[1], cnames[0])]
            pairs += [(f"{c} / {c.removesuffix(' compiled')}", c, c.removesuffix(" compiled")) for c in cnames]
        cell["ratios"] = {key: common.ratio(times[a], times[b]) for key, a, b in pairs}
        cell["cpu_time_ratios"] = {key: common.ratio(cpu[a], cpu[b]) for key, a, b in pairs}
        cell["pns_module_ms"] = {n: pns_module_time(m, batch, device) for n, m in models.items() if hasattr(m, "pns")}
        if profile and b in (12, 32):
            pns_name = next(n for n in names if n.endswith("+PnS"))
            cell["pns_stages_ms"] = stage_breakdown(models[pns_name], batch, device)
            if b == 12:
                cell["pns_top_ops"] = top_ops(models[pns_name], batch)
        if hasattr(batch, "num_scenes"):
            cell["batch"] = {"scenes": batch.num_scenes, "agents": batch.num_agents,
                             "pairs": pairs_of(batch) if pairs_of else None}
        else:
            valid = batch.agent_mask.any(-1)
            cell["batch"] = {"samples": batch.batch_size, "agents": int(valid.sum()),
                             "pairs": int(valid[:, 1:].sum()),
                             "lanes": int(batch.lane_mask.any(-1).sum()) if batch.lane_mask is not None else 0}
        out[f"B={b}"] = cell
        print(f"  B={b}: " + "  ".join(f"{n} {cell['models'][n]['median_ms']:.2f} ms" for n in cell["models"]),
              flush=True)
    return out


def check_targets(results: dict, params: dict) -> list[dict]:
    targets = []
    for threads, res in results.items():
        for b in (12, 32):
            key = f"B={b}"
            for fam, pair in (("gatraj", "GATraj+PnS / GATraj"), ("laformer", "LAformer+PnS / LAformer"),
                              ("laformer", "LAformer+HD+PnS / LAformer+HD")):
                if fam in res and key in res[fam]:
                    ratios = res[fam][key]["ratios"]
                    r = ratios[pair]
                    v, which = r[TARGET_STAT], "eager"
                    a, base = pair.split(" / ")
                    comp = ratios.get(f"{a} compiled / {base} compiled")
                    entry = {"eager": v}
                    if comp is not None:
                        entry["compiled"] = comp[TARGET_STAT]
                        if comp[TARGET_STAT] < v:
                            v, which = comp[TARGET_STAT], "compiled"
                    cell = res[fam][key]
                    stages = cell.get("pns_stages_ms", {})
                    pns_name = a if a in cell["pns_module_ms"] else None
                    times = cell["models"]
                    note = (f"{base} {times[base]['median_ms']:.1f} ms, {a} {times[a]['median_ms']:.1f} ms; inside "
                            f"the PnS module {cell['pns_module_ms'].get(pns_name, float('nan')):.2f} ms")
                    if stages and "+HD" not in pair:
                        note += " (" + ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "pns_module") + ")"
                    entry["note"] = note
                    targets.append({"target": f"PnS overhead {pair} at B={b}", "threads": threads,
                                    "threshold": f"<= {TARGET_OVERHEAD}", "value": v, "met": v <= TARGET_OVERHEAD,
                                    "ratio_of_medians": r["ratio_of_medians"] if which == "eager"
                                    else comp["ratio_of_medians"], "judged_on": which, **entry})
            if "laformer" in res and key in res["laformer"]:
                r = res["laformer"][key]["ratios"]["LAformer+HD / LAformer+PnS"]
                v = r[TARGET_STAT]
                t = PAPER_SPEEDUP[b]
                targets.append({"target": f"LAformer+HD / LAformer+PnS speed-up at B={b}", "threads": threads,
                                "threshold": f">= {t:.2f} (paper)", "value": v, "met": v >= t - 1e-9,
                                "ratio_of_medians": r["ratio_of_medians"]})
    if "LAformer+PnS" in params:
        v = params["LAformer+PnS"]["total"]
        targets.append({"target": "LAformer+PnS parameters", "threads": None, "threshold": "<= 377K (paper)",
                        "value": v, "met": v <= PAPER_PARAMS_LAFORMER_PNS})
    return targets


def markdown(payload: dict) -> str:
    lines = ["# Inference latency (warm, median of interleaved repeats)", ""]
    lines.append(common.env_markdown(payload["environment"]))
    lines.append(f"- headline: `threads={payload['headline_threads']}`; GATraj batches: zara2 test scenes, "
                 f"{'with' if payload['config']['gatraj_with_future'] else 'without'} ground truth; LAformer: "
                 f"{payload['config']['av2_samples']} real AV2 samples (10 Hz, 20+30 steps, HD lanes), repeated "
                 "for B > 74; LAformer always computes its loss (and +PnS its labels).")
    lines.append("")
    lines.append("## Parameters")
    lines.append(common.md_table(["model", "parameters", "of which PnS"],
                                 [[n, p["total"], p.get("pns", 0)] for n, p in payload["parameters"].items()]))
    for threads, res in payload["results"].items():
        lines += ["", f"## {threads}", ""]
        if "gatraj" in res:
            rows = []
            for key, c in res["gatraj"].items():
                r = c["ratios"]["GATraj+PnS / GATraj"]
                rows.append([key, c["batch"]["agents"], c["batch"]["pairs"], c["models"]["GATraj"]["median_ms"],
                             c["models"]["GATraj+PnS"]["median_ms"], r["ratio_of_medians"], r["paired_median_ratio"],
                             c["cpu_time_ratios"]["GATraj+PnS / GATraj"]["ratio_of_medians"],
                             c["pns_module_ms"]["GATraj+PnS"]])
            lines.append("GATraj (ETH/UCY zara2 test scenes), wall-clock ms (ratios: wall, paired wall, CPU time):")
            lines.append("")
            lines.append(common.md_table(["batch", "agents", "pairs", "GATraj", "GATraj+PnS", "ratio",
                                          "paired ratio", "CPU-time ratio", "in pns module"], rows, digits=3))
        if "laformer" in res:
            rows = []
            for key, c in res["laformer"].items():
                m, r = c["models"], c["ratios"]
                rows.append([key, c["batch"]["pairs"], m["LAformer"]["median_ms"], m["LAformer+PnS"]["median_ms"],
                             m["LAformer+HD"]["median_ms"], m["LAformer+HD+PnS"]["median_ms"],
                             r["LAformer+PnS / LAformer"]["ratio_of_medians"],
                             r["LAformer+HD+PnS / LAformer+HD"]["ratio_of_medians"],
                             r["LAformer+HD / LAformer+PnS"]["ratio_of_medians"],
                             c["cpu_time_ratios"]["LAformer+PnS / LAformer"]["ratio_of_medians"],
                             c["pns_module_ms"]["LAformer+PnS"]])
            lines += ["", "LAformer (Argoverse 2 samples), wall-clock ms:", ""]
            lines.append(common.md_table(["batch", "pairs", "LAformer", "+PnS", "+HD", "+HD+PnS", "PnS / base",
                                          "HD+PnS / HD", "HD / PnS", "PnS / base (CPU time)", "in pns module"],
                                         rows, digits=3))
    head = payload["results"].get(f"threads={payload['headline_threads']}", {})
    comp_rows = []
    for fam, cells in head.items():
        base, pns = COMPILED_NAMES[fam]
        for key, c in cells.items():
            m, r = c["models"], c["ratios"]
            if f"{base} compiled" in m:
                comp_rows.append([f"{fam} {key}", m[base]["median_ms"], m[pns]["median_ms"],
                                  m[f"{base} compiled"]["median_ms"], m[f"{pns} compiled"]["median_ms"],
                                  r[f"{pns} / {base}"]["paired_median_ratio"],
                                  r[f"{pns} compiled / {base} compiled"]["paired_median_ratio"]])
    if comp_rows:
        lines += ["", f"## Eager and compiled (torch.compile, inductor; threads={payload['headline_threads']}, ms)",
                  ""]
        lines.append(common.md_table(["case", "base", "+PnS", "base compiled", "+PnS compiled",
                                      "PnS overhead eager", "PnS overhead compiled"], comp_rows, digits=3))
    stage_rows, op_lines = [], []
    for fam, cells in head.items():
        for key, c in cells.items():
            if "pns_stages_ms" in c:
                st = c["pns_stages_ms"]
                stage_rows.append([f"{fam} {key}", st.get("pns_module", 0.0), st.get("trace_encoder", 0.0),
                                   st.get("tracer", 0.0), st.get("aggregator", 0.0), st.get("fusion", 0.0),
                                   st.get("labels", 0.0), st.get("other", 0.0)])
            if "pns_top_ops" in c:
                op_lines += ["", f"Top operators inside `model.pns`, {fam} {key} (torch.profiler, self CPU ms per "
                             "forward):", "", common.md_table(["op", "ms", "calls"],
                                                 [[o["op"], o["self_cpu_ms"], o["calls"]] for o in c["pns_top_ops"]],
                                                 digits=3)]
    if stage_rows:
        lines += ["", f"## Where PnS's time goes (threads={payload['headline_threads']}, ms per forward)", ""]
        lines.append(common.md_table(["case", "pns module", "trace encoder", "tracer", "aggregator", "fusion",
                                      "labels", "other (layout, softmax, top-K, loss, accuracy)"], stage_rows,
                                     digits=3))
        lines += op_lines
    lines += ["", "## Targets", ""]
    lines.append("Value: median of the per-round (paired) ratios; the ratio of the medians is shown next to it.")
    lines.append("")
    lines.append(common.md_table(["target", "threads", "threshold", "value", "judged on", "ratio of medians", "met"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   t.get("judged_on", "–"), t.get("ratio_of_medians", "–"),
                                   "yes" if t["met"] else "**no**"] for t in payload["targets"]], digits=3))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--batches", default=None, help="comma-separated batch sizes (default 1,12,32,128)")
    p.add_argument("--budget", type=float, default=None, help="seconds per (family, batch) cell (default 4)")
    p.add_argument("--families", default="gatraj,laformer")
    p.add_argument("--gatraj-with-future", action="store_true",
                   help="feed GATraj the ground-truth future too (then it computes its loss, +PnS its labels)")
    p.add_argument("--no-compile", action="store_true", help="leave out the torch.compile'd models")
    p.add_argument("--name", default="latency", help="result file stem")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    sizes = [int(x) for x in args.batches.split(",")] if args.batches else ([1, 12] if args.smoke else [1, 12, 32, 128])
    budget = args.budget if args.budget is not None else (0.2 if args.smoke else 4.0)
    min_rep, max_rep, warmup = (2, 3, 1) if args.smoke else (5, 60, 2)
    root = common.data_root(args.data_root)
    families = args.families.split(",")

    t_start = time.perf_counter()
    gat = gatraj_batches(root, sizes, args.seed, args.gatraj_with_future) if "gatraj" in families else {}
    laf, n_av2 = laformer_batches(root, sizes, args.seed) if "laformer" in families else ({}, 0)
    models: dict[str, dict] = {}
    if gat:
        models["gatraj"] = {n: m.to(device) for n, m in build_gatraj(args.seed).items()}
    if laf:
        models["laformer"] = {n: m.to(device) for n, m in build_laformer(args.seed).items()}
    params = {}
    for fam in models.values():
        for n, m in fam.items():
            params[n] = {"total": common.count_parameters(m)}
            if hasattr(m, "pns"):
                params[n]["pns"] = common.count_parameters(m.pns)

    results, envs = {}, []
    for threads in common.thread_settings(args.threads, args.smoke):
        common.set_threads(threads)
        envs.append(common.environment(device))
        key = f"threads={threads}"
        headline = threads == HEADLINE_THREADS
        reps = min_rep if headline else min(min_rep, 3)  # the other setting: fewer forced repeats
        print(f"[latency] {key}", flush=True)
        results[key] = {}
        compile_here = not (args.no_compile or args.smoke) and headline
        if gat:
            comp = compiled_models(models["gatraj"], COMPILED_NAMES["gatraj"]) if compile_here else None
            results[key]["gatraj"] = run_family(models["gatraj"], gat, device, budget, reps, max_rep, warmup,
                                                pairs_of=gatraj_pairs, profile=headline, compiled=comp)
        if laf:
            comp = compiled_models(models["laformer"], COMPILED_NAMES["laformer"]) if compile_here else None
            results[key]["laformer"] = run_family(models["laformer"], laf, device, budget, reps, max_rep, warmup,
                                                  profile=headline, compiled=comp)
    common.set_threads(common.DEFAULT_THREADS)

    from pns_plugin import PnSConfig

    payload = {
        "benchmark": "latency",
        "headline_threads": HEADLINE_THREADS,
        "environment": envs,
        "config": {"batch_sizes": sizes, "budget_s_per_cell": budget, "min_repeats": min_rep, "max_repeats": max_rep,
                   "warmup": warmup, "seed": args.seed, "gatraj_with_future": args.gatraj_with_future,
                   "av2_samples": n_av2, "pns_config": PnSConfig().to_dict(), "smoke": args.smoke,
                   "compiled": {"models": COMPILED_NAMES, "batches": list(COMPILED_BATCHES),
                                "enabled": not (args.no_compile or args.smoke),
                                "note": "torch.compile (inductor), headline thread setting only"}},
        "parameters": params,
        "results": results,
        "wall_time_s": time.perf_counter() - t_start,
    }
    payload["targets"] = check_targets(results, params)
    payload["files"] = common.write_results(args.name, payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


if __name__ == "__main__":
    main()
