"""Training throughput: the GATraj(+PnS) and LAformer+PnS training steps, before and after issue 12, eager and compiled.

    python -m benchmarks.training_throughput          # default run (~6 min on 2 shared cores, compiling included)
    python -m benchmarks.training_throughput --smoke  # under a minute (no compiled model; graph breaks counted)

Settings (real data, the trainer's published presets, through the shared
:class:`pns_plugin.engine.trainer.Trainer` ``train_step``: seed, augmentation, forward, backward,
clipping, optimiser step; DataLoaders as ``pns train`` builds them, ``num_workers = 0``):

- **GATraj** family: ETH/UCY zara2 *train* split of the GATraj protocol, 32 scenes per batch, GATraj
  preset (Adam 5e-4, cosine, clip 1.0), random rotation. Models: ``GATraj``, ``GATraj+PnS``,
  ``GATraj+PnS compiled`` (``TrainConfig.compile``: the training forward through ``torch.compile``) and
  ``GATraj+PnS before``: the same model with the backbone forwards of 33b4850, the commit before the
  fast training paths (:mod:`benchmarks.baseline_forwards`, everything else current);
- **LAformer** family: Argoverse 1 at 10 Hz (20 + 30 steps), map-free, 32 samples per batch, LAformer
  preset: ``LAformer+PnS`` and ``LAformer+PnS before``.

Each family's models run ``--rounds`` rounds of ``--steps`` steps, alternating round by round
(interleaved, the first model rotating), after ``--warmup`` untimed steps (the compiled model compiles
there, and recompiles once for dynamic shapes). Per step: data loading (``next(loader)`` +
``.to(device)``), the whole train step, and — with PnS — the time inside
:func:`pns_plugin.core.labels.predecessor_labels`. Ratios are medians of per-round ratios of the summed
step times. **Time per epoch is extrapolated** (mean data + step time × batches per epoch). A
``torch.profiler`` pass over a few GATraj+PnS steps (eager, and the "before" form) lists the top
operators by self CPU time. ``torch._dynamo.explain`` counts the graph breaks of GATraj and of the
attached GATraj+PnS training forward.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

TARGET_STEP_RATIO, TARGET_DATA_SHARE = 1.15, 0.10
TARGET_GATRAJ_SPEEDUP, TARGET_LAFORMER_SPEEDUP = 2.0, 1.5
#: the contract issue's limit: an attached model has at most this many more graph breaks than the plain one
EXTRA_GRAPH_BREAKS = 2
HEADLINE_THREADS = 1


class LabelTimer:
    """Wraps ``pns_plugin.core.module.predecessor_labels`` with a :class:`common.Stopwatch`."""

    def __init__(self, device) -> None:
        import pns_plugin.core.module as module

        self.module, self.original = module, module.predecessor_labels
        self.watch = common.Stopwatch(device)

    def __enter__(self) -> LabelTimer:
        original, watch = self.original, self.watch

        def timed(*args, **kwargs):
            with watch:
                return original(*args, **kwargs)

        self.module.predecessor_labels = timed
        return self

    def __exit__(self, *exc) -> None:
        self.module.predecessor_labels = self.original


class Runner:
    """One model with its trainer and an endless iterator over its training loader.

    Args:
        name: row name.
        backbone: ``"gatraj"`` or ``"laformer"``.
        pns: attach PnS.
        spec: the DataSpec of the loader.
        device, seed, max_steps: trainer settings.
        compile_: ``TrainConfig.compile``.
        before: run the steps with the pre-issue-12 backbone forwards installed.
    """

    def __init__(self, name: str, backbone: str, pns: bool, spec, device, seed: int, max_steps: int,
                 compile_: bool = False, before: bool = False) -> None:
        import pns_plugin
        from pns_plugin.data.registry import build_loader
        from pns_plugin.data.transforms import train_transform
        from pns_plugin.engine.config import TrainConfig
        from pns_plugin.engine.trainer import Trainer

        torch.manual_seed(seed)
        if backbone == "gatraj":
            from pns_backbones.gatraj import GATraj

            model = GATraj()
        else:
            from pns_backbones.laformer import LAformer

            model = LAformer()
        if pns:
            pns_plugin.attach(model)
        self.name, self.pns, self.before, self.compiled = name, pns, before, compile_
        self.loader = build_loader(spec, "train", train=True, progress=False)
        self.steps_per_epoch = len(self.loader)
        cfg = TrainConfig.preset(backbone, epochs=1, seed=seed, device=str(device), max_steps_per_epoch=max_steps,
                                 progress=False, compile=compile_)
        transform = train_transform(spec) if backbone == "gatraj" else None
        self.trainer = Trainer(model, cfg, out_dir=None, transform=transform)
        self.trainer.net.train()
        self.device = device
        self.epoch = 0
        self._it = self._new_iter()
        self.rows: list[dict[str, float]] = []

    def _new_iter(self):
        for obj in (getattr(self.loader, "batch_sampler", None), getattr(self.loader, "sampler", None)):
            if obj is not None and hasattr(obj, "set_epoch"):
                obj.set_epoch(self.epoch)
                break
        return iter(self.loader)

    def _next(self):
        try:
            return next(self._it)
        except StopIteration:
            self.epoch += 1
            self._it = self._new_iter()
            return next(self._it)

    def context(self):
        if not self.before:
            return contextlib.nullcontext()
        from benchmarks.baseline_forwards import install_frozen

        return install_frozen()

    def step(self, record: bool, labels: LabelTimer | None) -> float:
        common.sync(self.device)
        t0 = time.perf_counter()
        batch = self._next().to(self.device)
        common.sync(self.device)
        t1 = time.perf_counter()
        if labels is not None:
            labels.watch.reset()
        with self.context():
            self.trainer.train_step(batch)
        common.sync(self.device)
        t2 = time.perf_counter()
        self.trainer.step += 1
        if record:
            self.rows.append({"data_s": t1 - t0, "step_s": t2 - t1, "agents": _agents(batch),
                              "labels_s": labels.watch.total if labels else 0.0})
        return t2 - t1


def _agents(batch) -> int:
    return int(batch.num_agents) if hasattr(batch, "num_agents") else int(batch.agents.shape[0])


def summarize(r: Runner) -> dict[str, Any]:
    rows = r.rows
    data = [x["data_s"] for x in rows]
    step = [x["step_s"] for x in rows]
    total = sum(data) + sum(step)
    out = {
        "steps_measured": len(rows),
        "step": common.summarize(step),
        "data": common.summarize(data),
        "agents_per_s": sum(x["agents"] for x in rows) / total,
        "data_share": sum(data) / total,
        "batches_per_epoch": r.steps_per_epoch,
        "epoch_time_s_extrapolated": total / len(rows) * r.steps_per_epoch,
        "mean_agents_per_batch": statistics.fmean(x["agents"] for x in rows),
        "compiled": r.compiled,
        "before_issue_12": r.before,
    }
    if r.pns:
        out["labels"] = common.summarize([x["labels_s"] for x in rows])
        out["label_share_of_step"] = sum(x["labels_s"] for x in rows) / sum(step)
    return out


def run_family(runners: list[Runner], rounds: int, steps: int, warmup: int) -> dict[str, list[float]]:
    """Interleaved rounds; returns the summed step time of every round per runner."""
    per_round: dict[str, list[float]] = {r.name: [] for r in runners}
    with LabelTimer(runners[0].device) as labels:
        for r in runners:
            for _ in range(warmup):
                r.step(record=False, labels=labels if r.pns else None)
        for k in range(rounds):
            order = runners[k % len(runners):] + runners[: k % len(runners)]
            for r in order:
                per_round[r.name].append(sum(r.step(record=True, labels=labels if r.pns else None)
                                             for _ in range(steps)))
    return per_round


def profile_steps(r: Runner, steps: int, rows: int = 15) -> list[dict[str, Any]]:
    from torch.profiler import ProfilerActivity, profile

    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.device(r.device).type == "cuda" else [])
    with profile(activities=acts) as prof:
        for _ in range(steps):
            r.step(record=False, labels=None)
    table = []
    for ev in sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]:
        table.append({"op": ev.key, "self_cpu_ms": ev.self_cpu_time_total / 1e3 / steps,
                      "calls_per_step": ev.count / steps})
    return table


def graph_breaks(spec, seed: int) -> dict[str, Any]:
    """``torch._dynamo.explain`` of the training forward (train mode, one zara2 batch) of GATraj and of
    the attached GATraj+PnS: graphs, breaks and the distinct break reasons with their source lines."""
    from benchmarks.latency import build_gatraj
    from pns_plugin.data.registry import build_loader

    batch = next(iter(build_loader(spec, "train", train=True, progress=False)))
    out = {}
    for name, model in build_gatraj(seed).items():  # the same seeded pair the latency benchmark times
        model.train()
        torch._dynamo.reset()
        ex = torch._dynamo.explain(model)(batch)
        reasons = []
        for br in ex.break_reasons:
            frame = br.user_stack[-1] if br.user_stack else None
            where = f"{Path(frame.filename).name}:{frame.lineno}" if frame else "?"
            reasons.append(f"{br.reason.splitlines()[0][:100]} ({where})")
        out[name] = {"graphs": ex.graph_count, "graph_breaks": ex.graph_break_count,
                     "reasons": sorted(set(reasons))}
    torch._dynamo.reset()
    return out


def markdown(payload: dict) -> str:
    lines = ["# Training throughput (GATraj on ETH/UCY zara2, LAformer on Argoverse 1; before / after issue 12)", "",
             common.env_markdown(payload["environment"]), f"- headline: `threads={payload['headline_threads']}`",
             "- **before** = the same model with the backbone forwards of 33b4850 (`benchmarks/baseline_forwards.py`)",
             "- epoch time is **extrapolated** from the measured steps (mean data + step time × batches per epoch)",
             ""]
    for threads, res in payload["results"].items():
        lines += [f"## {threads}", ""]
        for family, fam in res["families"].items():
            lines += [f"### {family} ({fam['data']})", ""]
            rows = []
            for name, x in fam["models"].items():
                rows.append([name, x["steps_measured"], x["step"]["median_ms"], x["step"]["mean_ms"],
                             x["data"]["median_ms"], 100 * x["data_share"], x["agents_per_s"],
                             x["epoch_time_s_extrapolated"],
                             x["labels"]["median_ms"] if "labels" in x else "–",
                             100 * x["label_share_of_step"] if "label_share_of_step" in x else "–"])
            lines.append(common.md_table(["model", "steps", "step median ms", "step mean ms", "data median ms",
                                          "data % of iteration", "agents/s", "epoch s (extrapolated)",
                                          "labels ms", "labels % of step"], rows))
            lines += ["", "Ratios of step times (median of per-round ratios; ratio of medians in brackets):", ""]
            lines += [f"- {k}: {v['paired_median_ratio']:.3f} ({v['ratio_of_medians']:.3f})"
                      for k, v in fam["ratios"].items()]
            lines.append("")
        for title, key in (("a GATraj+PnS training step (eager)", "profile"),
                           ("the same step before issue 12", "profile_before")):
            if res.get(key):
                lines += [f"Top operators of {title} (self CPU, ms per step):", ""]
                lines.append(common.md_table(["op", "self CPU ms", "calls"],
                                             [[p["op"], p["self_cpu_ms"], p["calls_per_step"]] for p in res[key]]))
                lines.append("")
    if payload.get("graph_breaks"):
        lines += ["## torch.compile graph breaks (training forward, `torch._dynamo.explain`)", ""]
        for name, g in payload["graph_breaks"].items():
            lines.append(f"- {name}: {g['graphs']} graphs, {g['graph_breaks']} breaks")
            lines += [f"  - {r}" for r in g["reasons"]]
        lines.append("")
    lines += ["## Targets", ""]
    lines.append(common.md_table(["target", "threads", "threshold", "value", "met"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   "yes" if t["met"] else "**no**"] for t in payload["targets"]], digits=3))
    return "\n".join(lines)


def _ratios(per_round: dict[str, list[float]], pairs: list[tuple[str, str, str]]) -> dict[str, dict[str, float]]:
    return {label: common.ratio(per_round[a], per_round[b]) for label, a, b in pairs
            if a in per_round and b in per_round}


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--steps", type=int, default=4, help="steps per model per round")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps per model (compilation happens here)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--profile-steps", type=int, default=3, help="profiled GATraj+PnS steps (0 = none)")
    p.add_argument("--no-compile", action="store_true", help="leave out the compiled model and the graph breaks")
    p.add_argument("--no-laformer", action="store_true", help="leave out the LAformer family")
    p.add_argument("--name", default="training_throughput")
    args = p.parse_args(argv)
    if args.smoke:
        args.rounds, args.steps, args.warmup, args.profile_steps, args.batch_size = 2, 1, 2, 1, 4
    device = torch.device(args.device)
    from pns_plugin import PnSConfig
    from pns_plugin.data.spec import DataSpec

    root = common.data_root(args.data_root)
    gspec = DataSpec(dataset="eth_ucy", subset="zara2", protocol="gatraj", data_root=root,
                     batch_size=args.batch_size, min_agents=1, num_workers=0, seed=args.seed)
    lspec = DataSpec(dataset="argoverse1", data_root=root, batch_size=args.batch_size, rate_hz=10, map=None,
                     num_workers=0, seed=args.seed, limit=200 if args.smoke else None)
    t_start = time.perf_counter()
    results, envs = {}, []
    for threads in common.thread_settings(args.threads, args.smoke):
        common.set_threads(threads)
        envs.append(common.environment(device))
        print(f"[training] threads={threads}", flush=True)
        rounds, steps = args.rounds, args.steps
        if threads != HEADLINE_THREADS and not args.smoke:  # the other setting: a shorter run (time budget)
            rounds, steps = min(rounds, 2), min(steps, 3)
        max_steps = None
        families: dict[str, Any] = {}
        res: dict[str, Any] = {"families": families}
        g = [Runner("GATraj", "gatraj", False, gspec, device, args.seed, max_steps),
             Runner("GATraj+PnS", "gatraj", True, gspec, device, args.seed, max_steps),
             Runner("GATraj+PnS before", "gatraj", True, gspec, device, args.seed, max_steps, before=True)]
        if not (args.no_compile or args.smoke):  # smoke: no compilation (minutes on a cold cache)
            g.append(Runner("GATraj+PnS compiled", "gatraj", True, gspec, device, args.seed, max_steps, compile_=True))
        per_round = run_family(g, rounds, steps, args.warmup)
        families["GATraj"] = {
            "data": f"ETH/UCY zara2 train, {args.batch_size} scenes per batch",
            "models": {r.name: summarize(r) for r in g},
            "ratios": _ratios(per_round, [
                ("GATraj+PnS / GATraj", "GATraj+PnS", "GATraj"),
                ("GATraj+PnS before / GATraj+PnS (speed-up, eager)", "GATraj+PnS before", "GATraj+PnS"),
                ("GATraj+PnS before / GATraj+PnS compiled (speed-up, compiled)", "GATraj+PnS before",
                 "GATraj+PnS compiled"),
                ("GATraj+PnS compiled / GATraj+PnS", "GATraj+PnS compiled", "GATraj+PnS")]),
        }
        if args.profile_steps:
            res["profile"] = profile_steps(g[1], args.profile_steps)
            res["profile_before"] = profile_steps(g[2], args.profile_steps)
        del g
        if not args.no_laformer:
            lf = [Runner("LAformer+PnS", "laformer", True, lspec, device, args.seed, max_steps),
                  Runner("LAformer+PnS before", "laformer", True, lspec, device, args.seed, max_steps, before=True)]
            per_round = run_family(lf, rounds, steps, args.warmup)
            families["LAformer"] = {
                "data": f"Argoverse 1 train at 10 Hz (20 + 30 steps), map-free, {args.batch_size} samples per batch",
                "models": {r.name: summarize(r) for r in lf},
                "ratios": _ratios(per_round, [("LAformer+PnS before / LAformer+PnS (speed-up)", "LAformer+PnS before",
                                               "LAformer+PnS")]),
            }
        results[f"threads={threads}"] = res
        for fam in families.values():
            for name, x in fam["models"].items():
                print(f"  {name}: step {x['step']['median_ms']:.1f} ms, data {100 * x['data_share']:.2f} %", flush=True)
    breaks = None
    if not args.no_compile:
        common.set_threads(HEADLINE_THREADS)
        breaks = graph_breaks(gspec, args.seed)
    common.set_threads(common.DEFAULT_THREADS)
    payload = {
        "benchmark": "training_throughput",
        "headline_threads": HEADLINE_THREADS,
        "environment": envs,
        "config": {"gatraj_data": "eth_ucy/zara2/train (gatraj protocol)", "laformer_data": "argoverse1/train, 10 Hz",
                   "batch_size": args.batch_size, "rounds": args.rounds, "steps_per_round": args.steps,
                   "warmup": args.warmup, "gatraj_optimizer": "Adam 5e-4, cosine, clip 1.0",
                   "laformer_optimizer": "Adam 1e-3, multistep, no clip", "gatraj_augmentation": "random rotation",
                   "num_workers": 0, "pns_config": PnSConfig().to_dict(), "smoke": args.smoke,
                   "before": "backbone forwards of 33b4850 (benchmarks/baseline_forwards.py), all else current",
                   "epoch_time": "extrapolated: mean (data + step) time x batches per epoch"},
        "results": results,
        "graph_breaks": breaks,
        "wall_time_s": None,
    }
    payload["targets"] = check_targets(payload)
    payload["wall_time_s"] = time.perf_counter() - t_start
    payload["files"] = common.write_results(args.name, payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


def check_targets(payload: dict) -> list[dict]:
    targets = []
    for threads, res in payload["results"].items():
        fams = res["families"]
        g = fams.get("GATraj")
        if g:
            r = g["ratios"]
            v = r["GATraj+PnS / GATraj"]["paired_median_ratio"]
            ms = {name: x["step"]["median_ms"] for name, x in g["models"].items()}
            targets.append({"target": "GATraj+PnS / GATraj training step time", "threads": threads,
                            "threshold": f"<= {TARGET_STEP_RATIO}", "value": v, "met": v <= TARGET_STEP_RATIO,
                            "note": f"step medians: GATraj {ms['GATraj']:.0f} ms, GATraj+PnS "
                                    f"{ms['GATraj+PnS']:.0f} ms, GATraj+PnS before {ms['GATraj+PnS before']:.0f} ms"})
            eager = r["GATraj+PnS before / GATraj+PnS (speed-up, eager)"]["paired_median_ratio"]
            comp = r.get("GATraj+PnS before / GATraj+PnS compiled (speed-up, compiled)", {}).get("paired_median_ratio")
            best, which = (eager, "eager") if comp is None or eager >= comp else (comp, "compiled")
            targets.append({"target": "GATraj+PnS training step speed-up over 33b4850 (best of eager / compiled)",
                            "threads": threads, "threshold": f">= {TARGET_GATRAJ_SPEEDUP:g}", "value": best,
                            "met": best >= TARGET_GATRAJ_SPEEDUP, "judged_on": which, "eager": eager,
                            "compiled": comp})
            if "GATraj+PnS compiled / GATraj+PnS" in r:
                v = r["GATraj+PnS compiled / GATraj+PnS"]["paired_median_ratio"]
                targets.append({"target": "GATraj+PnS compiled / eager training step", "threads": threads,
                                "threshold": "< 1", "value": v, "met": v < 1.0,
                                "note": f"step medians: compiled {ms.get('GATraj+PnS compiled', float('nan')):.0f} ms, "
                                        f"eager {ms['GATraj+PnS']:.0f} ms (after warm-up and recompilation)"})
            for name, x in g["models"].items():
                targets.append({"target": f"{name}: data loading share of the iteration", "threads": threads,
                                "threshold": f"< {TARGET_DATA_SHARE:.0%}", "value": x["data_share"],
                                "met": x["data_share"] < TARGET_DATA_SHARE})
        lf = fams.get("LAformer")
        if lf:
            v = lf["ratios"]["LAformer+PnS before / LAformer+PnS (speed-up)"]["paired_median_ratio"]
            targets.append({"target": "LAformer+PnS training step speed-up over 33b4850", "threads": threads,
                            "threshold": f">= {TARGET_LAFORMER_SPEEDUP:g}", "value": v,
                            "met": v >= TARGET_LAFORMER_SPEEDUP})
    gb = payload.get("graph_breaks")
    if gb:
        plain, attached = gb["GATraj"]["graph_breaks"], gb["GATraj+PnS"]["graph_breaks"]
        targets.append({"target": "graph breaks of the attached model under torch.compile",
                        "model": "GATraj+PnS training forward", "threads": None,
                        "threshold": f"<= plain + {EXTRA_GRAPH_BREAKS} (plain: {plain})",
                        "value": attached, "met": attached <= plain + EXTRA_GRAPH_BREAKS, "plain": plain})
    return targets


if __name__ == "__main__":
    main()
