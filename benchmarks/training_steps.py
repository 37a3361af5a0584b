"""Training steps of every model × {backbone, paper form, extended form}, compiled vs eager, FLOPs, runs per hour.

    python -m benchmarks.training_steps           # default run (~15-25 min on 2 shared cores, compiling included)
    python -m benchmarks.training_steps --smoke   # seconds: tiny splits, one round, no compilation, no runs

Issue 38's measurements, all on real batches (:mod:`benchmarks.training_cases`: the run records'
configurations at batch 16, trained through the shared ``Trainer.train_step``: seed, augmentation, forward,
loss, backward, clipping, Adam):

1. **Steps**: the five cases (GATraj zara2; LAformer map-free and with the lane module on Argoverse 1's OSM road
   map and on the Argoverse 2 sensor logs' HD lanes) × the three arms (backbone, paper form, extended form),
   eager, at 1 and 2 intra-op threads. The arms of a *dataset* (a case and its map-free counterpart) run in
   interleaved rounds (rotating order; every arm trains on the same prefetched batches in the same order, so
   the arms' steps are like for like), after warm-up steps. Ratios are medians of per-round ratios.
2. **Compiled vs eager**: ``TrainConfig.compile`` (``torch.compile`` of the training forward; AOTAutograd
   compiles the backward) for GATraj+PnS and LAformer+PnS, both forms, interleaved with the eager arm, after
   warm-up steps in which it compiles and recompiles; graph breaks and recompiles are counted
   (``torch._dynamo.utils.counters``) with their reasons.
3. **The limit**: a float32 matmul microbenchmark (square sizes, 1 and 2 threads) gives this CPU's achieved
   peak FLOP/s; each arm's training step is counted with ``torch.utils.flop_counter.FlopCounterMode``
   (forward + backward; the optimiser's element-wise work is not counted) and divided by its measured step time:
   the fraction of the peak it reaches (a roofline table).
4. **Runs per hour**: a short real training (``Trainer.fit`` of GATraj+PnS paper form on zara2 for ``--run-steps``
   steps, data loading included, in fresh processes): one run on two threads against two one-thread runs side
   by side.

The machine is shared: the load average at the start and the end is in the results (``environment`` and
``load``); ratios are taken side by side in one run, so contention hits both arms of a ratio alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common
from benchmarks.training_cases import CASES, FORMS, PACKED, Runner, data_spec, interleaved_steps, pns_dict, prefetch

HEADLINE_THREADS = 1
TARGET_PAPER, TARGET_EXTENDED, TARGET_LANE, TARGET_COMPILED = 1.3, 1.15, 3.0, 0.9
#: The cases whose PnS overhead issue 38 sets targets for (the others are reported).
PNS_TARGET_CASES = ("gatraj_zara2", "laformer_av1")
#: Interleaved groups: the cases of one dataset run side by side (the lane-module ratio needs both).
GROUPS = (("gatraj_zara2",), ("laformer_av1", "laformer_av1_roadmap"), ("laformer_av2s", "laformer_av2s_hd"))
COMPILED_CASES = ("gatraj_zara2", "laformer_av1")
MATMUL_SIZES = (64, 128, 256, 512, 1024, 2048)


# ------------------------------------------------------------------------------------------ steps
def run_steps(runners: dict[str, Runner], batches: dict[str, list], threads_list: list[int], rounds: int,
              steps: int, warmup: int) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for threads in threads_list:
        common.set_threads(threads)
        res: dict[str, Any] = {"load_start": _load(), "groups": {}}
        for group in GROUPS:
            arms = [r for r in runners.values() if r.case.name in group and not r.compiled]
            if not arms:
                continue
            case_batches = {c: batches[c] for c in group if c in batches}
            # one batch list per case; the runners of a group interleave, each on its own case's batches
            per_round = _interleave_cases(arms, case_batches, rounds, steps, warmup)
            res["groups"]["+".join(group)] = {
                "models": {r.name: {**common.summarize([t / steps for t in per_round[r.name]]),
                                    "parameters": r.parameters} for r in arms},
                "per_round_s": per_round}
        res["load_end"] = _load()
        results[f"threads={threads}"] = res
        print(f"[steps] threads={threads} done (load {res['load_end']})", flush=True)
    return results


def _interleave_cases(arms: list[Runner], case_batches: dict[str, list], rounds: int, steps: int,
                      warmup: int) -> dict[str, list[float]]:
    per_round: dict[str, list[float]] = {r.name: [] for r in arms}
    for r in arms:
        b = case_batches[r.case.name]
        for i in range(warmup):
            r.step(b[i % len(b)])
    for k in range(rounds):
        order = arms[k % len(arms):] + arms[: k % len(arms)]
        for r in order:
            b = case_batches[r.case.name]
            per_round[r.name].append(sum(r.step(b[(warmup + k * steps + j) % len(b)]) for j in range(steps)))
    return per_round


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else []


def step_ratios(results: dict[str, Any]) -> dict[str, Any]:
    """Per thread setting: paper / backbone, extended / backbone per case, lane module / map-free."""
    out = {}
    for threads, res in results.items():
        per_round = {}
        for g in res["groups"].values():
            per_round.update(g["per_round_s"])
        ratios = {}
        for name, case in CASES.items():
            base = f"{name}/backbone"
            if base not in per_round:
                continue
            for form in ("paper", "extended", PACKED):
                arm = f"{name}/{form}"
                if arm in per_round:
                    ratios[f"{arm} / {base}"] = common.ratio(per_round[arm], per_round[base])
            if f"{name}/{PACKED}" in per_round and f"{name}/paper" in per_round:
                ratios[f"{name}/{PACKED} / {name}/paper"] = common.ratio(per_round[f"{name}/{PACKED}"],
                                                                          per_round[f"{name}/paper"])
            if case.map_free and f"{case.map_free}/backbone" in per_round:
                for form in FORMS:
                    a, b = f"{name}/{form}", f"{case.map_free}/{form}"
                    if a in per_round and b in per_round:
                        ratios[f"{a} / {b}"] = common.ratio(per_round[a], per_round[b])
        out[threads] = ratios
    return out


# ------------------------------------------------------------------------------------------ compiled
class DynamoCounters:
    """Graph breaks and recompiles seen by ``torch._dynamo`` while a block runs (with their reasons)."""

    def __init__(self) -> None:
        self.recompile_reasons: list[str] = []

    def __enter__(self) -> DynamoCounters:
        import logging

        from torch._dynamo.utils import counters

        self._before = {k: dict(v) for k, v in counters.items()}
        self._handler = _Collect(self.recompile_reasons)
        self._logger = logging.getLogger("torch._dynamo")
        try:
            torch._logging.set_logs(recompiles=True)
        except Exception:  # noqa: BLE001 - logging knobs differ between torch versions; counts still work
            pass
        self._logger.addHandler(self._handler)
        return self

    def __exit__(self, *exc) -> None:
        from torch._dynamo.utils import counters

        self._logger.removeHandler(self._handler)
        try:
            torch._logging.set_logs()
        except Exception:  # noqa: BLE001
            pass
        breaks: dict[str, int] = {}
        for k, v in counters.get("graph_break", {}).items():
            n = v - self._before.get("graph_break", {}).get(k, 0)
            if n > 0:
                breaks[_short_reason(k)] = breaks.get(_short_reason(k), 0) + n
        self.graph_breaks = breaks
        stats = {k: v - self._before.get("stats", {}).get(k, 0) for k, v in counters.get("stats", {}).items()}
        self.stats = {k: v for k, v in stats.items() if v}


def _short_reason(reason: str) -> str:
    """A graph-break reason's first line and, when present, its developer context (what broke, where)."""
    lines = [x.strip() for x in str(reason).splitlines() if x.strip()]
    context = next((x for x in lines if x.startswith("Developer debug context")), None)
    return " — ".join([lines[0] if lines else str(reason)] + ([context] if context else []))[:300]


class _Collect:
    """A ``logging`` handler keeping the first line of every recompile message."""

    level = 0

    def __init__(self, sink: list[str]) -> None:
        self.sink = sink

    def handle(self, record) -> bool:
        msg = record.getMessage()
        if "ecompil" in msg:
            lines = [x.strip() for x in msg.splitlines() if x.strip()]
            self.sink.append(" | ".join(lines[:3])[:300])
        return True

    def __getattr__(self, name):  # the rest of the Handler interface
        if name in ("filters", "lock"):
            return [] if name == "filters" else None
        raise AttributeError(name)


def run_compiled(case_names, forms, root, batch_size: int, seed: int, device, batches: dict[str, list],
                 threads_list: list[int], rounds: int, steps: int, warmup: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for case_name in case_names:
        case = CASES[case_name]
        spec = data_spec(case, root, batch_size, seed, False)
        for form in forms:
            common.set_threads(threads_list[0])
            eager = Runner(case, form, spec, seed, device)
            torch._dynamo.reset()
            comp = Runner(case, form, spec, seed, device, compile_=True)
            key = f"{case_name}/{form}"
            out[key] = {}
            with DynamoCounters() as dyn:
                t0 = time.perf_counter()
                b = batches[case_name]
                for i in range(warmup):
                    comp.step(b[i % len(b)])
                compile_s = time.perf_counter() - t0
            for threads in threads_list:
                common.set_threads(threads)
                with DynamoCounters() as during:
                    per_round = interleaved_steps([eager, comp], b, rounds, steps, 1)  # warm: 1 step each
                out[key][f"threads={threads}"] = {
                    "eager": common.summarize([t / steps for t in per_round[eager.name]]),
                    "compiled": common.summarize([t / steps for t in per_round[comp.name]]),
                    "ratio": common.ratio(per_round[comp.name], per_round[eager.name]),
                    "recompiles_while_timed": during.stats.get("unique_graphs", 0),
                    "recompile_reasons_while_timed": sorted(set(during.recompile_reasons))[:10],
                    "load": _load(),
                }
            out[key]["warmup"] = {"steps": warmup, "seconds": compile_s, "graph_breaks": dyn.graph_breaks,
                                  "graph_break_count": sum(dyn.graph_breaks.values()),
                                  "stats": dyn.stats, "unique_graphs": dyn.stats.get("unique_graphs", 0),
                                  "recompile_reasons": sorted(set(dyn.recompile_reasons))[:20]}
            print(f"[compiled] {key}: " + ", ".join(f"{t} {v['ratio']['paired_median_ratio']:.2f}x"
                                                    for t, v in out[key].items() if t.startswith("threads")),
                  flush=True)
            del eager, comp
            torch._dynamo.reset()
    return out


# ------------------------------------------------------------------------------------------ roofline
def matmul_peak(threads_list: list[int], sizes=MATMUL_SIZES, budget_s: float = 1.0) -> dict[str, Any]:
    """Achieved float32 FLOP/s of ``a @ b`` (square, contiguous), best of repeated calls, per thread count."""
    out = {}
    for threads in threads_list:
        common.set_threads(threads)
        rows = {}
        for n in sizes:
            a, b = torch.randn(n, n), torch.randn(n, n)
            c = torch.empty(n, n)
            torch.mm(a, b, out=c)
            times, t_end = [], time.perf_counter() + budget_s
            while time.perf_counter() < t_end or len(times) < 3:
                t0 = time.perf_counter()
                torch.mm(a, b, out=c)
                times.append(time.perf_counter() - t0)
            rows[str(n)] = {"best_s": min(times), "median_s": statistics.median(times),
                            "gflops_best": 2 * n ** 3 / min(times) / 1e9,
                            "gflops_median": 2 * n ** 3 / statistics.median(times) / 1e9, "calls": len(times)}
        out[f"threads={threads}"] = {"sizes": rows, "peak_gflops": max(r["gflops_best"] for r in rows.values())}
    return out


def step_flops(runner: Runner, batch) -> dict[str, Any]:
    """FLOPs of one training step (forward + backward, counted by ``FlopCounterMode``), by operator."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        runner.step(batch)
    counts = fc.get_flop_counts().get("Global", {})
    return {"flops": int(fc.get_total_flops()),
            "by_op": {str(k).split("'")[1] if "'" in str(k) else str(k): int(v) for k, v in counts.items()}}


# ------------------------------------------------------------------------------------------ packed numerics
def packed_numerics(case_name: str, root, batch_size: int, seed: int, device, batches: list,
                    steps: int) -> dict[str, Any]:
    """The opt-in packed paper form against the default paper form, from the same seed and batches: the first
    training forward's outputs and loss, the loss of every step of a short training, and the test metrics after
    it (``evaluate`` on the case's test split)."""
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.evaluation import default_ks, evaluate

    case = CASES[case_name]
    spec = data_spec(case, root, batch_size, seed, False) if batches else None
    arms = {form: Runner(case, form, spec, seed, device) for form in ("paper", PACKED)}
    first = {}
    for form, r in arms.items():
        r.trainer.net.train()
        torch.manual_seed(seed)
        with torch.no_grad():
            out = r.trainer.net(batches[0].to(device))
        first[form] = {k: v.detach() for k, v in out.items() if isinstance(v, torch.Tensor) and v.is_floating_point()}
    diffs = {k: float((first["paper"][k] - first[PACKED][k]).abs().max()) for k in first["paper"]
             if first["paper"][k].shape == first[PACKED][k].shape and first["paper"][k].numel()}
    losses = {form: [] for form in arms}
    for i in range(steps):
        for form, r in arms.items():
            row = r.trainer.train_step(batches[i % len(batches)].to(device))
            r.trainer.step += 1
            losses[form].append(row["loss"])
    test = build_loader(spec, "test", train=False, progress=False)
    ks = default_ks(arms["paper"].model_spec)
    metrics = {form: evaluate(r.model, test, ks, "per_agent", device) for form, r in arms.items()}
    scalar = {k: v for k, v in metrics["paper"].items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return {"first_forward_max_abs_diff": diffs, "steps": steps,
            "loss_max_abs_diff": max(abs(a - b) for a, b in zip(losses["paper"], losses[PACKED])),
            "final_loss": {f: v[-1] for f, v in losses.items()},
            "test_metrics": {f: {k: m[k] for k in scalar if k in m} for f, m in metrics.items()},
            "test_metric_max_rel_diff": max((abs(metrics[PACKED][k] - v) / abs(v) for k, v in scalar.items()
                                             if v and k in metrics[PACKED]), default=0.0)}


# ------------------------------------------------------------------------------------------ runs per hour
def _short_run(case_name: str, form: str, threads: int, steps: int, root: str | None, seed: int) -> dict:
    """One short real training (``Trainer.fit``, data loading included) in this process; prints a JSON line."""
    torch.set_num_threads(threads)
    from pns_plugin.data.registry import build_loader

    case = CASES[case_name]
    spec = data_spec(case, root, 16, seed, False)
    t0 = time.perf_counter()
    runner = Runner(case, form, spec, seed, "cpu")
    loader = build_loader(spec, "train", train=True, progress=False)
    t1 = time.perf_counter()
    done = 0
    while done < steps:
        for batch in loader:
            runner.trainer.train_step(batch)
            runner.trainer.step += 1
            done += 1
            if done == steps:
                break
    t2 = time.perf_counter()
    return {"setup_s": t1 - t0, "train_s": t2 - t1, "steps": steps, "threads": threads}


def runs_per_hour(case_name: str, form: str, steps: int, root: str | None, seed: int) -> dict[str, Any]:
    """One process on two threads, then two one-thread processes side by side, each training ``steps`` steps."""
    def cmd(threads: int) -> list[str]:
        return [sys.executable, "-m", "benchmarks.training_steps", "--short-run",
                f"{case_name},{form},{threads},{steps}", "--seed", str(seed)] + (["--data-root", root] if root else [])

    # the pair first, so that the file cache is warmed by the pair, never against it
    t0 = time.perf_counter()
    procs = [subprocess.Popen(cmd(1), cwd=common.REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"}) for _ in range(2)]
    outs = [p.communicate() for p in procs]
    wall_pair = time.perf_counter() - t0
    t0 = time.perf_counter()
    one = subprocess.run(cmd(2), cwd=common.REPO_ROOT, capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "2"})
    wall_two_threads = time.perf_counter() - t0
    if one.returncode or any(p.returncode for p in procs):
        raise RuntimeError("short run failed: " + (one.stderr + "".join(e for _, e in outs))[-2000:])
    parse = [json.loads(one.stdout.strip().splitlines()[-1])] + [json.loads(o.strip().splitlines()[-1])
                                                                   for o, _ in outs]
    train_pair = max(p["train_s"] for p in parse[1:])
    return {"case": case_name, "form": form, "steps": steps, "order": "the pair first, then the two-thread run",
            "training_only_steps_per_hour": {"one_run_two_threads": 3600 * steps / parse[0]["train_s"],
                                             "two_runs_one_thread": 2 * 3600 * steps / train_pair},
            "one_run_two_threads": {"wall_s": wall_two_threads, **parse[0],
                                    "runs_per_hour": 3600 / wall_two_threads},
            "two_runs_one_thread": {"wall_s": wall_pair, "runs": parse[1:], "runs_per_hour": 2 * 3600 / wall_pair},
            "faster": "two one-thread runs" if 2 / wall_pair > 1 / wall_two_threads else "one two-thread run",
            "load_end": _load()}


# ------------------------------------------------------------------------------------------ report
def check_targets(payload: dict) -> list[dict]:
    targets = []
    profile = payload.get("profile_reading") or {}
    for threads, ratios in payload["ratios"].items():
        for case in PNS_TARGET_CASES:
            for form, limit in (("paper", TARGET_PAPER), ("extended", TARGET_EXTENDED)):
                key = f"{case}/{form} / {case}/backbone"
                if key not in ratios:
                    continue
                v = ratios[key]["paired_median_ratio"]
                t = {"target": f"{case}: {form} form / backbone training step", "threads": threads,
                     "threshold": f"<= {limit}", "value": v, "met": v <= limit}
                if not t["met"]:
                    t["note"] = "; ".join(x for x in (_flops_note(payload, case, form), profile.get(case)) if x)
                targets.append(t)
        for name, case in CASES.items():
            if case.map_free:
                key = f"{name}/backbone / {case.map_free}/backbone"
                if key in ratios:
                    v = ratios[key]["paired_median_ratio"]
                    note = "; ".join(x for x in (_lane_note(payload, name, threads), profile.get(name)) if x)
                    targets.append({"target": f"{name}: lane module / map-free training step", "threads": threads,
                                    "threshold": f"<= {TARGET_LANE}", "value": v, "met": v <= TARGET_LANE,
                                    **({} if v <= TARGET_LANE else {"note": note})})
    for key, res in (payload.get("compiled") or {}).items():
        for threads, r in res.items():
            if not threads.startswith("threads="):
                continue
            v = r["ratio"]["paired_median_ratio"]
            t = {"target": f"{key}: compiled / eager training step", "threads": threads,
                 "threshold": f"<= {TARGET_COMPILED}", "value": v, "met": v <= TARGET_COMPILED}
            if not t["met"]:
                w = res["warmup"]
                reasons = "; ".join(f"{k} (x{n})" for k, n in sorted(w["graph_breaks"].items(),
                                                                      key=lambda kv: -kv[1])[:4])
                t["note"] = (f"{w['graph_break_count']} graph breaks, {w['unique_graphs']} graphs compiled in the "
                             f"{w['steps']} warm-up steps ({w['seconds']:.0f} s), {r['recompiles_while_timed']} more "
                             f"while timed; breaks: {reasons or 'none'}; recompiles: "
                             f"{'; '.join(w['recompile_reasons'][:3]) or 'none'}")
            targets.append(t)
    return targets


def _flops_note(payload: dict, case: str, form: str) -> str:
    flops = payload.get("flops") or {}
    a, b = flops.get(f"{case}/{form}"), flops.get(f"{case}/backbone")
    if not (a and b):
        return ""
    return (f"the {form} form's step has {a['flops'] / max(b['flops'], 1):.2f}x the backbone's FLOPs "
            f"({b['flops'] / 1e9:.2f} -> {a['flops'] / 1e9:.2f} GFLOP, FlopCounterMode)")


def _lane_note(payload: dict, name: str, threads: str) -> str:
    fl = (payload.get("flops") or {}).get(f"{name}/backbone")
    fm = (payload.get("flops") or {}).get(f"{CASES[name].map_free}/backbone")
    if not (fl and fm):
        return ""
    text = (f"the lane module multiplies the step's FLOPs by {fl['flops'] / max(fm['flops'], 1):.1f} "
            f"({fm['flops'] / 1e9:.2f} -> {fl['flops'] / 1e9:.2f} GFLOP per step)")
    rows = {r["arm"]: r for r in roofline_rows(payload) if r["threads"] == threads}
    a, b = rows.get(f"{name}/backbone"), rows.get(f"{CASES[name].map_free}/backbone")
    if a and b and a.get("fraction_of_peak") and b.get("fraction_of_peak"):
        text += (f" and runs them at {a['fraction_of_peak']:.2f} of the matmul peak against the map-free step's "
                 f"{b['fraction_of_peak']:.2f} (the rest of the ratio: smaller, less efficient kernels)")
    return text


def roofline_rows(payload: dict) -> list[dict]:
    rows = []
    peak = payload.get("matmul") or {}
    for threads, res in payload.get("steps", {}).items():
        p = (peak.get(threads) or {}).get("peak_gflops")
        for g in res["groups"].values():
            for arm, m in g["models"].items():
                f = (payload.get("flops") or {}).get(arm)
                if not f:
                    continue
                achieved = f["flops"] / (m["median_ms"] / 1e3) / 1e9
                rows.append({"arm": arm, "threads": threads, "gflop_per_step": f["flops"] / 1e9,
                             "step_median_ms": m["median_ms"], "achieved_gflops": achieved,
                             "peak_gflops": p, "fraction_of_peak": achieved / p if p else None})
    return rows


def markdown(payload: dict) -> str:
    env = payload["environment"]
    lines = ["# Training steps: backbone / paper form / extended form, compiled vs eager, FLOPs, runs per hour", "",
             common.env_markdown(env),
             f"- **shared machine**: 2 cores shared with other jobs; load average at start {payload['load_start']}, "
             f"at end {payload['load_end']}. Ratios are side by side in one run (interleaved rounds, medians of "
             "per-round ratios), so contention hits both arms of a ratio alike; absolute times are not a quiet "
             "machine's",
             f"- batch 16, {payload['config']['rounds']} rounds x {payload['config']['steps']} steps after "
             f"{payload['config']['warmup']} warm-up steps per arm; the cases (`benchmarks/training_cases.py`):", ""]
    lines += [f"  - `{c}`: {t}" for c, t in payload["config"]["cases"].items()]
    lines.append("")
    for threads, res in payload["steps"].items():
        lines += [f"## Steps, {threads} (load {res['load_start']} -> {res['load_end']})", ""]
        rows = []
        for g in res["groups"].values():
            for arm, m in g["models"].items():
                rows.append([arm, m["median_ms"], m["q1_ms"], m["q3_ms"], m["n"], m["parameters"]])
        lines.append(common.md_table(["arm", "step median ms", "q1", "q3", "rounds", "parameters"], rows))
        lines += ["", "Ratios (median of per-round ratios; ratio of medians in brackets):", ""]
        lines += [f"- {k}: **{v['paired_median_ratio']:.3f}** ({v['ratio_of_medians']:.3f})"
                  for k, v in payload["ratios"][threads].items()]
        lines.append("")
    if payload.get("compiled"):
        lines += ["## Compiled vs eager (`TrainConfig.compile`)", ""]
        rows = []
        for key, res in payload["compiled"].items():
            for threads, r in res.items():
                if threads.startswith("threads="):
                    rows.append([key, threads, r["eager"]["median_ms"], r["compiled"]["median_ms"],
                                 r["ratio"]["paired_median_ratio"], r["recompiles_while_timed"]])
        lines.append(common.md_table(["arm", "threads", "eager ms", "compiled ms", "compiled / eager",
                                      "graphs compiled while timed"], rows))
        lines.append("")
        for key, res in payload["compiled"].items():
            w = res["warmup"]
            lines.append(f"- {key}: warm-up {w['steps']} steps, {w['seconds']:.0f} s, {w['unique_graphs']} graphs, "
                         f"{w['graph_break_count']} graph breaks")
            lines += [f"  - break x{n}: {k}" for k, n in sorted(w["graph_breaks"].items(), key=lambda kv: -kv[1])]
            lines += [f"  - recompile: {r}" for r in w["recompile_reasons"][:6]]
        lines.append("")
    if payload.get("matmul"):
        lines += ["## The limit: float32 matmul (achieved GFLOP/s, best call)", ""]
        sizes = list(next(iter(payload["matmul"].values()))["sizes"])
        lines.append(common.md_table(["threads", *[f"n={s}" for s in sizes], "peak"],
                                     [[t, *[r["sizes"][s]["gflops_best"] for s in sizes], r["peak_gflops"]]
                                      for t, r in payload["matmul"].items()], digits=1))
        lines += ["", "## Roofline: each training step's FLOPs and the fraction of that peak it reaches", ""]
        lines.append(common.md_table(["arm", "threads", "GFLOP per step", "step ms", "achieved GFLOP/s",
                                      "fraction of peak"],
                                     [[r["arm"], r["threads"], r["gflop_per_step"], r["step_median_ms"],
                                       r["achieved_gflops"], r["fraction_of_peak"]] for r in payload["roofline"]],
                                     digits=3))
        lines.append("")
    if payload.get("packed_numerics"):
        lines += ["## The opt-in packed paper form (`PnSConfig.packed_encoder_attention`): ratio and numbers", "",
                  "Not bit-identical (other GEMM shapes), so **not adopted**: available for the next evidence "
                  "reruns (issue 39). Same seed, same batches, against the default paper form:", ""]
        for c, n in payload["packed_numerics"].items():
            ratio = {t: r.get(f"{c}/{PACKED} / {c}/paper", {}).get("paired_median_ratio")
                     for t, r in payload["ratios"].items()}
            lines.append(f"- {c}: step time packed / default "
                         + ", ".join(f"{t} {v:.3f}" for t, v in ratio.items() if v is not None)
                         + "; first forward max |diff| "
                         + ", ".join(f"{k} {v:.2e}" for k, v in n["first_forward_max_abs_diff"].items())
                         + f"; loss max |diff| over {n['steps']} steps {n['loss_max_abs_diff']:.2e}; test metrics "
                         + "; ".join(f"{k} {n['test_metrics']['paper'][k]:.4f} vs {n['test_metrics'][PACKED][k]:.4f}"
                                     for k in sorted(n["test_metrics"]["paper"],
                                                     key=lambda k: ("ADE" not in k and "FDE" not in k, k))[:4])
                         + f" (max relative diff {n['test_metric_max_rel_diff']:.2e})")
        lines.append("")
    if payload.get("runs_per_hour"):
        r = payload["runs_per_hour"]
        lines += ["## Runs per hour (a short real training, data loading included, fresh processes)", "",
                  f"{r['case']} / {r['form']}, {r['steps']} steps per run:", "",
                  common.md_table(["setting", "wall s", "runs per hour"],
                                  [["one run, 2 threads", r["one_run_two_threads"]["wall_s"],
                                    r["one_run_two_threads"]["runs_per_hour"]],
                                   ["two runs side by side, 1 thread each", r["two_runs_one_thread"]["wall_s"],
                                    r["two_runs_one_thread"]["runs_per_hour"]]]),
                  "", f"Faster: **{r['faster']}** (load at end {r['load_end']}; {r['order']}). Training steps per "
                  "hour without process start and data setup: one run on 2 threads "
                  f"{r['training_only_steps_per_hour']['one_run_two_threads']:,.0f}, two one-thread runs "
                  f"{r['training_only_steps_per_hour']['two_runs_one_thread']:,.0f}.", ""]
    lines += ["## Targets", ""]
    lines.append(common.md_table(["target", "threads", "threshold", "value", "met", "note"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   "yes" if t["met"] else "**no**", t.get("note", "")] for t in payload["targets"]],
                                 digits=3))
    return "\n".join(lines)


def _profile_reading(out: Path) -> dict[str, str]:
    path = out / "training_profile.json"
    if not path.exists():
        return {}
    lines = json.loads(path.read_text()).get("reading") or []
    return {line.split(":", 1)[0]: "profile (training_profile.md): " + line.split(":", 1)[1].strip() for line in lines}


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=2, help="steps per arm per round")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps per eager arm")
    p.add_argument("--compile-warmup", type=int, default=3, help="untimed steps of a compiled arm (it compiles)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of the cases")
    p.add_argument("--no-compile", action="store_true")
    p.add_argument("--compile-rounds", type=int, default=4, help="interleaved rounds of compiled vs eager")
    p.add_argument("--compile-forms", default="paper", help="PnS forms timed compiled (comma-separated)")
    p.add_argument("--no-packed", action="store_true", help="leave out the opt-in packed paper-form arm")
    p.add_argument("--numerics-steps", type=int, default=40,
                   help="training steps of the packed-vs-default numerical comparison (0: none)")
    p.add_argument("--run-steps", type=int, default=60, help="steps of each short run (0: no runs-per-hour part)")
    p.add_argument("--short-run", default=None, help=argparse.SUPPRESS)
    p.add_argument("--name", default="training_steps")
    args = p.parse_args(argv)
    root = common.data_root(args.data_root)
    if args.short_run:
        case_name, form, threads, steps = args.short_run.split(",")
        print(json.dumps(_short_run(case_name, form, int(threads), int(steps), root, args.seed)), flush=True)
        return {}
    cases = [c for c in args.cases.split(",") if c]
    if args.smoke:
        args.rounds, args.steps, args.warmup, args.batch_size, args.run_steps = 1, 1, 1, 4, 0
        args.numerics_steps = 2
        args.no_compile = True
        cases = ["laformer_av1", "laformer_av1_roadmap"]
    device = torch.device(args.device)
    threads_list = common.thread_settings(args.threads, args.smoke)
    load_start = _load()
    t_start = time.perf_counter()
    envs = [common.environment(device)]
    need = args.warmup + args.rounds * args.steps
    batches = {c: prefetch(CASES[c], root, args.batch_size, args.seed, max(need, args.compile_warmup + 1 +
                                                                           args.rounds * args.steps), args.smoke)
               for c in cases}
    common.set_threads(threads_list[0])
    runners = {}
    for c in cases:
        spec = data_spec(CASES[c], root, args.batch_size, args.seed, args.smoke)
        for form in FORMS + ((PACKED,) if c in PNS_TARGET_CASES and not args.no_packed else ()):
            r = Runner(CASES[c], form, spec, args.seed, device)
            runners[r.name] = r
    print(f"[steps] {len(runners)} arms built", flush=True)
    steps = run_steps(runners, batches, threads_list, args.rounds, args.steps, args.warmup)
    common.set_threads(HEADLINE_THREADS)
    flops = {name: step_flops(r, batches[r.case.name][0]) for name, r in runners.items()}
    del runners
    matmul = matmul_peak(threads_list, MATMUL_SIZES[:3] if args.smoke else MATMUL_SIZES,
                         0.05 if args.smoke else 1.0)
    compiled = None
    if not args.no_compile:
        compiled = run_compiled([c for c in COMPILED_CASES if c in cases], tuple(args.compile_forms.split(",")), root,
                                args.batch_size, args.seed, device, batches, threads_list, args.compile_rounds,
                                args.steps, args.compile_warmup)
    numerics = None
    if args.numerics_steps and not args.no_packed:
        common.set_threads(HEADLINE_THREADS)
        numerics = {c: packed_numerics(c, root, args.batch_size, args.seed, device, batches[c], args.numerics_steps)
                    for c in cases if c in PNS_TARGET_CASES}
    rph = None
    if args.run_steps and "gatraj_zara2" in cases:
        rph = runs_per_hour("gatraj_zara2", "paper", args.run_steps, root, args.seed)
    common.set_threads(common.DEFAULT_THREADS)
    payload = {
        "benchmark": "training_steps", "headline_threads": HEADLINE_THREADS, "environment": envs,
        "load_start": load_start, "load_end": _load(),
        "config": {"batch_size": args.batch_size, "rounds": args.rounds, "steps": args.steps, "warmup": args.warmup,
                   "compile_warmup": args.compile_warmup, "smoke": args.smoke, "forms": list(FORMS),
                   "cases": {c: CASES[c].title for c in cases},
                   "pns": {f: pns_dict(f) for f in FORMS},
                   "run_steps": args.run_steps},
        "results": steps, "steps": steps, "ratios": step_ratios(steps), "flops": flops, "matmul": matmul,
        "compiled": compiled, "runs_per_hour": rph, "packed_numerics": numerics, "wall_time_s": None,
        "profile_reading": _profile_reading(Path(args.out)),
    }
    payload["roofline"] = roofline_rows(payload)
    payload["targets"] = check_targets(payload)
    payload["wall_time_s"] = time.perf_counter() - t_start
    md = markdown(payload)
    payload["files"] = common.write_results(args.name, payload, md, Path(args.out))
    print(md)
    return payload


if __name__ == "__main__":
    main()
