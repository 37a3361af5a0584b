"""Where a training step's time goes: ``torch.profiler`` over real steps of GATraj+PnS and LAformer+PnS (issue 38).

    python -m benchmarks.training_profile            # ~1-4 min: paper form / backbone, zara2, Argoverse 1; lane modules
    python -m benchmarks.training_profile --smoke    # seconds (one step, tiny Argoverse 1 split)

Each profiled arm (:mod:`benchmarks.training_cases`: GATraj on zara2 and LAformer map-free on Argoverse 1, the
backbone and the paper form; the LAformer backbone with the lane module on the OSM road map and on the Argoverse 2
sensor logs' HD lanes, and map-free on the latter; batch 16, one intra-op thread) runs a few warm-up steps, then
``--steps`` full training steps
(``Trainer.train_step``: forward, loss, backward, clipping, Adam) under ``torch.profiler``. Reported per step:

- wall time, the number of ATen operator calls and the sum of their self CPU time (the rest of the wall time is
  Python and dispatch outside any operator);
- the top operators by self CPU time;
- the forward time of each named submodule (``record_function`` ranges opened by module hooks: the backbone's
  parts, PnS's encoder with its GRU and self-attention, the tracer, the aggregation, the fusion);
- the backward by autograd node (``autograd::engine::evaluate_function: …``, inclusive CPU time);
- host synchronisations and data-dependent shapes: ``aten::item`` / ``aten::_local_scalar_dense`` (a tensor
  read on the host), ``aten::nonzero``, ``aten::unique*``, ``aten::masked_select`` calls per step.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common
from benchmarks.training_cases import CASES, Runner, data_spec, prefetch

#: Submodules whose forward gets its own profiler range (those that exist in a model).
MODULES = (
    "encoder", "interaction", "global_graph", "lane_aware", "decoder",
    "encoder.agent_subgraph", "encoder.lane_subgraph", "encoder.map_interaction",
    "pns", "pns.encoder", "pns.encoder.embed", "pns.encoder.gru", "pns.encoder.attend", "pns.encoder.norm",
    "pns.tracer", "pns.aggregator", "pns.fusion", "pns.trace_encoder",
)
#: Methods and core functions (not module forwards) that get a range too: ``(module path, attribute)``; a
#: path starting with ``:`` names a Python module (its function is wrapped where ``PnSModule.forward`` looks it up).
METHODS = (
    ("pns.tracer", "edge_logits"), ("pns.aggregator", "step_tokens"), ("pns.aggregator", "forward"),
    (":pns_plugin.core.module", "predecessor_labels"), (":pns_plugin.core.module", "segment_log_softmax"),
    (":pns_plugin.core.module", "select_top_k"), (":pns_plugin.core.module", "SegmentLayout"),
    (":pns_plugin.core.module", "pns_loss"), (":pns_plugin.core.module", "segment_topk"),
)
HOST_SYNC_OPS = ("aten::item", "aten::_local_scalar_dense", "aten::nonzero", "aten::unique_dim",
                 "aten::_unique2", "aten::masked_select", "aten::nonzero_static")
ARMS = (("gatraj_zara2", "paper"), ("gatraj_zara2", "backbone"), ("laformer_av1", "paper"),
        ("laformer_av1", "backbone"), ("laformer_av1_roadmap", "backbone"), ("laformer_av2s", "backbone"),
        ("laformer_av2s_hd", "backbone"))
#: (lane-module case, its map-free case): the lane module's reading compares their backbone arms.
LANE_PAIRS = (("laformer_av1_roadmap", "laformer_av1"), ("laformer_av2s_hd", "laformer_av2s"))
BACKWARD_PREFIX = "autograd::engine::evaluate_function: "


class ModuleRanges:
    """Forward pre/post hooks that open and close a ``record_function("module::<name>")`` per submodule."""

    def __init__(self, model: torch.nn.Module, names=MODULES, methods=METHODS) -> None:
        import importlib

        self.handles, self.open, self.patched = [], [], []
        mods = dict(model.named_modules())
        for path, attr in methods:
            owner = importlib.import_module(path[1:]) if path.startswith(":") else mods.get(path)
            if owner is None or not hasattr(owner, attr):
                continue
            original = getattr(owner, attr)
            label = f"module::{path.lstrip(':').split('.')[-1] if path.startswith(':') else path}.{attr}"
            self.patched.append((owner, attr, original, attr in vars(owner)))
            setattr(owner, attr, _ranged(original, label))
        for name in names:
            if name in mods:
                m = mods[name]
                self.handles.append(m.register_forward_pre_hook(self._enter(name)))
                self.handles.append(m.register_forward_hook(self._exit))

    def _enter(self, name: str):
        def hook(module, args):
            rf = torch.profiler.record_function(f"module::{name}")
            rf.__enter__()
            self.open.append(rf)
        return hook

    def _exit(self, module, args, output):
        self.open.pop().__exit__(None, None, None)

    def remove(self) -> None:
        for h in self.handles:
            h.remove()
        for owner, attr, original, own in reversed(self.patched):
            if own:
                setattr(owner, attr, original)
            else:
                delattr(owner, attr)


def _ranged(fn, label: str):
    """``fn`` inside ``record_function(label)``."""
    def wrapped(*args, **kwargs):
        with torch.profiler.record_function(label):
            return fn(*args, **kwargs)
    return wrapped


def profile_arm(runner: Runner, batches: list, warmup: int, steps: int, top: int = 20) -> dict[str, Any]:
    from torch.profiler import ProfilerActivity, profile

    for i in range(warmup):
        runner.step(batches[i % len(batches)])
    ranges = ModuleRanges(runner.model)
    walls = []
    try:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for i in range(steps):
                t0 = time.perf_counter()
                runner.step(batches[(warmup + i) % len(batches)])
                walls.append(time.perf_counter() - t0)
    finally:
        ranges.remove()
    events = prof.key_averages()
    aten = [e for e in events if e.key.startswith("aten::")]
    wall_ms = 1e3 * sum(walls) / steps
    out: dict[str, Any] = {
        "arm": runner.name, "steps": steps, "wall_ms_per_step": wall_ms,
        "aten_calls_per_step": sum(e.count for e in aten) / steps,
        "aten_self_cpu_ms_per_step": sum(e.self_cpu_time_total for e in aten) / 1e3 / steps,
        "parameters": runner.parameters,
    }
    out["outside_operators_ms_per_step"] = wall_ms - out["aten_self_cpu_ms_per_step"]
    out["top_ops"] = [{"op": e.key, "self_cpu_ms": e.self_cpu_time_total / 1e3 / steps,
                       "calls_per_step": e.count / steps,
                       "share_of_step": e.self_cpu_time_total / 1e3 / steps / wall_ms}
                      for e in sorted(aten, key=lambda e: e.self_cpu_time_total, reverse=True)[:top]]
    out["modules_forward"] = [{"module": e.key[len("module::"):], "cpu_ms": e.cpu_time_total / 1e3 / steps,
                               "calls_per_step": e.count / steps, "share_of_step": e.cpu_time_total / 1e3 / steps
                               / wall_ms}
                              for e in events if e.key.startswith("module::")]
    out["modules_forward"].sort(key=lambda r: r["module"])
    back = [e for e in events if e.key.startswith(BACKWARD_PREFIX)]
    out["backward_total_ms_per_step"] = sum(e.self_cpu_time_total for e in back) / 1e3 / steps  # self: no overlap
    out["backward_nodes"] = [{"node": e.key[len(BACKWARD_PREFIX):], "cpu_ms": e.cpu_time_total / 1e3 / steps,
                              "calls_per_step": e.count / steps,
                              "share_of_step": e.cpu_time_total / 1e3 / steps / wall_ms}
                             for e in sorted(back, key=lambda e: e.cpu_time_total, reverse=True)[:top]]
    out["host_syncs_per_step"] = {e.key: e.count / steps for e in events if e.key in HOST_SYNC_OPS}
    opt = [e for e in events if e.key.startswith("Optimizer.step")]
    out["optimizer_ms_per_step"] = sum(e.cpu_time_total for e in opt) / 1e3 / steps
    return out


def markdown(payload: dict) -> str:
    lines = ["# Where a training step's time goes (torch.profiler, real batches, batch 16)", "",
             common.env_markdown(payload["environment"]), f"- threads: {payload['threads']}",
             "- machine: 2 cores **shared** with other jobs; load average at start "
             f"{payload['load_start']}, at end {payload['load_end']} (the profile's proportions are what matter)",
             ""]
    for arm in payload["results"]:
        lines += [f"## {arm['arm']}", "",
                  f"- wall time {arm['wall_ms_per_step']:.1f} ms per step; {arm['aten_calls_per_step']:,.0f} ATen "
                  f"calls per step, {arm['aten_self_cpu_ms_per_step']:.1f} ms of operator self time, "
                  f"{arm['outside_operators_ms_per_step']:.1f} ms outside operators (Python, autograd bookkeeping, "
                  "dispatch)",
                  f"- backward (autograd nodes, self) {arm['backward_total_ms_per_step']:.1f} ms; optimiser step "
                  f"{arm['optimizer_ms_per_step']:.1f} ms",
                  "- host syncs / data-dependent shapes per step: "
                  + (", ".join(f"`{k}` {v:g}" for k, v in sorted(arm["host_syncs_per_step"].items())) or "none"), ""]
        lines += ["Forward time by submodule (inclusive CPU ms per step):", ""]
        lines.append(common.md_table(["module", "ms", "calls", "% of step"],
                                     [[m["module"], m["cpu_ms"], m["calls_per_step"], 100 * m["share_of_step"]]
                                      for m in arm["modules_forward"]], digits=2))
        lines += ["", "Top operators (self CPU ms per step):", ""]
        lines.append(common.md_table(["op", "ms", "calls", "% of step"],
                                     [[o["op"], o["self_cpu_ms"], o["calls_per_step"], 100 * o["share_of_step"]]
                                      for o in arm["top_ops"]], digits=2))
        lines += ["", "Backward by autograd node (inclusive CPU ms per step):", ""]
        lines.append(common.md_table(["node", "ms", "calls", "% of step"],
                                     [[o["node"], o["cpu_ms"], o["calls_per_step"], 100 * o["share_of_step"]]
                                      for o in arm["backward_nodes"]], digits=2))
        lines.append("")
    if payload.get("reading"):
        lines += ["## Reading (derived from the numbers above by `benchmarks/training_profile.py`)", ""]
        lines += [f"- {r}" for r in payload["reading"]]
        lines.append("")
    return "\n".join(lines)


def reading(results: list[dict]) -> list[str]:
    """A few sentences computed from the profiles: the paper form's extra time and its biggest parts."""
    by = {r["arm"]: r for r in results}
    out = []
    for case in ("gatraj_zara2", "laformer_av1"):
        p, b = by.get(f"{case}/paper"), by.get(f"{case}/backbone")
        if not (p and b):
            continue
        extra = p["wall_ms_per_step"] - b["wall_ms_per_step"]
        mods = {m["module"]: m["cpu_ms"] for m in p["modules_forward"]}
        parts = [f"{name} forward {mods[name]:.1f} ms" for name in
                 ("pns.encoder.gru", "pns.encoder.attend", "pns.encoder", "pns.tracer", "pns.aggregator",
                  "pns.fusion", "pns") if name in mods]
        bnodes = sorted(p["backward_nodes"], key=lambda n: n["cpu_ms"], reverse=True)[:3]
        out.append(f"{case}: paper form {p['wall_ms_per_step']:.0f} ms vs backbone {b['wall_ms_per_step']:.0f} ms "
                   f"per step ({p['wall_ms_per_step'] / b['wall_ms_per_step']:.2f}x, +{extra:.0f} ms); "
                   + "; ".join(parts) + "; largest backward nodes: "
                   + ", ".join(f"{n['node']} {n['cpu_ms']:.1f} ms" for n in bnodes)
                   + f"; ATen calls {b['aten_calls_per_step']:,.0f} -> {p['aten_calls_per_step']:,.0f} per step")
    for lane, free in LANE_PAIRS:
        m, f = by.get(f"{lane}/backbone"), by.get(f"{free}/backbone")
        if not (m and f):
            continue
        mods = {x["module"]: x["cpu_ms"] for x in m["modules_forward"]}
        parts = [f"{name} forward {mods[name]:.1f} ms" for name in
                 ("encoder.lane_subgraph", "encoder.map_interaction", "encoder.agent_subgraph", "global_graph",
                  "lane_aware", "decoder") if name in mods]
        ops = ", ".join(f"{o['op']} {o['self_cpu_ms']:.1f} ms" for o in m["top_ops"][:4])
        bnodes = ", ".join(f"{n['node']} {n['cpu_ms']:.1f} ms" for n in m["backward_nodes"][:3])
        out.append(f"{lane}: lane module {m['wall_ms_per_step']:.0f} ms vs map-free {f['wall_ms_per_step']:.0f} ms "
                   f"per step ({m['wall_ms_per_step'] / f['wall_ms_per_step']:.1f}x); " + "; ".join(parts)
                   + f"; top operators {ops}; largest backward nodes {bnodes}; ATen calls "
                   f"{f['aten_calls_per_step']:,.0f} -> {m['aten_calls_per_step']:,.0f} per step")
    return out


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3, help="profiled steps per arm")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--name", default="training_profile")
    args = p.parse_args(argv)
    arms = ARMS
    if args.smoke:
        args.steps, args.warmup, args.batch_size = 1, 1, 4
        arms = (("laformer_av1", "paper"), ("laformer_av1", "backbone"))
    threads = int(args.threads.split(",")[0]) if args.threads else 1
    common.set_threads(threads)
    device = torch.device(args.device)
    root = common.data_root(args.data_root)
    load_start = [round(x, 2) for x in os.getloadavg()]
    t0 = time.perf_counter()
    env = [common.environment(device)]
    results, cache = [], {}
    for case_name, form in arms:
        case = CASES[case_name]
        if case_name not in cache:
            cache[case_name] = prefetch(case, root, args.batch_size, args.seed, args.warmup + args.steps, args.smoke)
        runner = Runner(case, form, data_spec(case, root, args.batch_size, args.seed, args.smoke), args.seed, device)
        print(f"[profile] {runner.name}", flush=True)
        results.append(profile_arm(runner, cache[case_name], args.warmup, args.steps))
        del runner
    common.set_threads(common.DEFAULT_THREADS)
    payload = {"benchmark": "training_profile", "threads": threads, "headline_threads": threads,
               "environment": env, "load_start": load_start,
               "load_end": [round(x, 2) for x in os.getloadavg()],
               "config": {"batch_size": args.batch_size, "steps": args.steps, "warmup": args.warmup,
                          "arms": [f"{c}/{f}" for c, f in arms], "smoke": args.smoke,
                          "cases": {c: CASES[c].title for c, _ in arms}},
               "results": {f"threads={threads}": results}, "targets": [], "wall_time_s": None}
    payload["reading"] = reading(results)
    payload["wall_time_s"] = time.perf_counter() - t0
    md = markdown({**payload, "results": results})
    payload["files"] = common.write_results(args.name, payload, md, Path(args.out))
    print(md)
    return payload


if __name__ == "__main__":
    main()
