"""Training throughput: GATraj vs GATraj+PnS on ETH/UCY zara2 (GATraj protocol), step by step.

    python -m benchmarks.training_throughput          # default run (~3 min on 2 shared cores)
    python -m benchmarks.training_throughput --smoke  # seconds

Setting: the real zara2 *train* split of the GATraj protocol (SR-LSTM files, leave-one-out), 32
scenes per batch, the trainer's GATraj preset (Adam 5e-4, cosine, clip 1.0) and augmentation
(random rotation), through the shared :class:`pns_plugin.engine.trainer.Trainer` (``train_step``: seed,
augmentation, forward, backward, clipping, optimiser step). The DataLoader is the one
``pns train`` uses (``num_workers = 0``: loading happens in the training process).

Each model runs ``--rounds`` rounds of ``--steps`` steps (4 × 8; at the non-headline thread
setting at most 2 × 6), the models alternating round by round (interleaved), after ``--warmup``
untimed steps. Per step we time (wall clock, CUDA synchronised):
data loading (``next(loader)`` + ``.to(device)``), the whole train step, and — with PnS — the
time inside :func:`pns_plugin.core.labels.predecessor_labels` (a timer wrapped around the module's
reference to it). **Time per epoch is extrapolated**: mean (data + step) time × batches per epoch
(``max_steps_per_epoch`` bounds the measured part; the full epoch is not run). A short
``torch.profiler`` pass over PnS training steps lists the top operators by self CPU time.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

TARGET_STEP_RATIO, TARGET_DATA_SHARE = 1.15, 0.10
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
    """One model with its trainer and an endless iterator over its training loader."""

    def __init__(self, name: str, pns: bool, spec, device, seed: int, max_steps: int) -> None:
        from pns_backbones.gatraj import GATraj

        import pns_plugin
        from pns_plugin.data.registry import build_loader
        from pns_plugin.data.transforms import train_transform
        from pns_plugin.engine.config import TrainConfig
        from pns_plugin.engine.trainer import Trainer

        torch.manual_seed(seed)
        model = GATraj()
        if pns:
            pns_plugin.attach(model)
        self.name, self.pns = name, pns
        self.loader = build_loader(spec, "train", train=True, progress=False)
        self.steps_per_epoch = len(self.loader)
        cfg = TrainConfig(epochs=1, lr=5e-4, eta_min=1e-5, clip=1.0, scheduler="cosine", seed=seed,
                          device=str(device), max_steps_per_epoch=max_steps, progress=False)
        self.trainer = Trainer(model, cfg, out_dir=None, transform=train_transform(spec))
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

    def step(self, record: bool, labels: LabelTimer | None) -> None:
        common.sync(self.device)
        t0 = time.perf_counter()
        batch = self._next().to(self.device)
        common.sync(self.device)
        t1 = time.perf_counter()
        if labels is not None:
            labels.watch.reset()
        self.trainer.train_step(batch)
        common.sync(self.device)
        t2 = time.perf_counter()
        self.trainer.step += 1
        if record:
            self.rows.append({"data_s": t1 - t0, "step_s": t2 - t1, "scenes": batch.num_scenes,
                              "agents": batch.num_agents, "labels_s": labels.watch.total if labels else 0.0})


def summarize(r: Runner) -> dict[str, Any]:
    rows = r.rows
    data = [x["data_s"] for x in rows]
    step = [x["step_s"] for x in rows]
    total = sum(data) + sum(step)
    mean_iter = total / len(rows)
    out = {
        "steps_measured": len(rows),
        "step": common.summarize(step),
        "data": common.summarize(data),
        "scenes_per_s": sum(x["scenes"] for x in rows) / total,
        "agents_per_s": sum(x["agents"] for x in rows) / total,
        "data_share": sum(data) / total,
        "batches_per_epoch": r.steps_per_epoch,
        "epoch_time_s_extrapolated": mean_iter * r.steps_per_epoch,
        "mean_agents_per_batch": statistics.fmean(x["agents"] for x in rows),
    }
    if r.pns:
        labels = sum(x["labels_s"] for x in rows)
        out["labels"] = common.summarize([x["labels_s"] for x in rows])
        out["label_share_of_step"] = labels / sum(step)
    return out


def profile_steps(r: Runner, steps: int, labels: LabelTimer, rows: int = 15) -> list[dict[str, Any]]:
    from torch.profiler import ProfilerActivity, profile

    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.device(r.device).type == "cuda" else [])
    with profile(activities=acts) as prof:
        for _ in range(steps):
            r.step(record=False, labels=labels)
    table = []
    for ev in sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]:
        table.append({"op": ev.key, "self_cpu_ms": ev.self_cpu_time_total / 1e3 / steps, "calls_per_step":
                      ev.count / steps})
    return table


def markdown(payload: dict) -> str:
    lines = ["# Training throughput (GATraj protocol, ETH/UCY zara2 train, 32 scenes per batch)", "",
             common.env_markdown(payload["environment"]), f"- headline: `threads={payload['headline_threads']}`",
             "- epoch time is **extrapolated** from the measured steps (mean data + step time × batches per epoch)",
             ""]
    for threads, res in payload["results"].items():
        lines += [f"## {threads}", ""]
        rows = []
        for name, x in res["models"].items():
            rows.append([name, x["steps_measured"], x["step"]["median_ms"], x["step"]["mean_ms"],
                         x["data"]["median_ms"], 100 * x["data_share"], x["scenes_per_s"], x["agents_per_s"],
                         x["epoch_time_s_extrapolated"],
                         x["labels"]["median_ms"] if "labels" in x else "–",
                         100 * x["label_share_of_step"] if "label_share_of_step" in x else "–"])
        lines.append(common.md_table(["model", "steps", "step median ms", "step mean ms", "data median ms",
                                      "data % of iteration", "scenes/s", "agents/s", "epoch s (extrapolated)",
                                      "labels ms", "labels % of step"], rows))
        r = res["step_ratio"]
        lines += ["", f"GATraj+PnS / GATraj step time: {r['ratio_of_medians']:.3f} (ratio of medians), "
                  f"{r['paired_median_ratio']:.3f} (median of per-round ratios)", ""]
        if res.get("profile"):
            lines += ["Top operators of a GATraj+PnS training step (self CPU, ms per step):", ""]
            lines.append(common.md_table(["op", "self CPU ms", "calls"],
                                         [[p["op"], p["self_cpu_ms"], p["calls_per_step"]] for p in res["profile"]]))
            lines.append("")
    lines += ["## Targets", ""]
    lines.append(common.md_table(["target", "threads", "threshold", "value", "met"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   "yes" if t["met"] else "**no**"] for t in payload["targets"]], digits=3))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--steps", type=int, default=8, help="steps per model per round")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--profile-steps", type=int, default=3, help="profiled GATraj+PnS steps (0 = none)")
    p.add_argument("--name", default="training_throughput")
    args = p.parse_args(argv)
    if args.smoke:
        args.rounds, args.steps, args.warmup, args.profile_steps = 2, 1, 1, 1
    device = torch.device(args.device)
    from pns_plugin import PnSConfig
    from pns_plugin.data.spec import DataSpec

    spec = DataSpec(dataset="eth_ucy", subset="zara2", protocol="gatraj", data_root=common.data_root(args.data_root),
                    batch_size=args.batch_size, min_agents=1, num_workers=0, seed=args.seed)
    t_start = time.perf_counter()
    results, envs = {}, []
    for threads in common.thread_settings(args.threads, args.smoke):
        common.set_threads(threads)
        envs.append(common.environment(device))
        print(f"[training] threads={threads}", flush=True)
        rounds, steps = args.rounds, args.steps
        if threads != HEADLINE_THREADS and not args.smoke:  # the other setting: a shorter run (time budget)
            rounds, steps = min(rounds, 2), min(steps, 6)
        max_steps = rounds * steps + args.warmup
        runners = [Runner("GATraj", False, spec, device, args.seed, max_steps),
                   Runner("GATraj+PnS", True, spec, device, args.seed, max_steps)]
        with LabelTimer(device) as labels:
            for r in runners:
                for _ in range(args.warmup):
                    r.step(record=False, labels=labels if r.pns else None)
            for k in range(rounds):
                for r in runners[k % 2:] + runners[: k % 2]:
                    for _ in range(steps):
                        r.step(record=True, labels=labels if r.pns else None)
            prof = profile_steps(runners[1], args.profile_steps, labels) if args.profile_steps else []
        models = {r.name: summarize(r) for r in runners}
        step_ratio = common.ratio([x["step_s"] for x in runners[1].rows], [x["step_s"] for x in runners[0].rows])
        results[f"threads={threads}"] = {"models": models, "step_ratio": step_ratio, "profile": prof}
        for name, x in models.items():
            print(f"  {name}: step {x['step']['median_ms']:.1f} ms, data {100 * x['data_share']:.2f} %, "
                  f"{x['scenes_per_s']:.1f} scenes/s", flush=True)
    common.set_threads(common.DEFAULT_THREADS)
    targets = []
    for threads, res in results.items():
        v = res["step_ratio"]["paired_median_ratio"]  # steps of the two models alternate round by round
        targets.append({"target": "GATraj+PnS / GATraj training step time (median of per-round ratios)",
                        "threads": threads, "threshold": f"<= {TARGET_STEP_RATIO}", "value": v,
                        "met": v <= TARGET_STEP_RATIO, "ratio_of_medians": res["step_ratio"]["ratio_of_medians"]})
        for name, x in res["models"].items():
            targets.append({"target": f"{name}: data loading share of the iteration", "threads": threads,
                            "threshold": f"< {TARGET_DATA_SHARE:.0%}", "value": x["data_share"],
                            "met": x["data_share"] < TARGET_DATA_SHARE})
    payload = {
        "benchmark": "training_throughput",
        "headline_threads": HEADLINE_THREADS,
        "environment": envs,
        "config": {"dataset": "eth_ucy/zara2/train (gatraj protocol)", "batch_size": args.batch_size,
                   "rounds": args.rounds, "steps_per_round": args.steps, "warmup": args.warmup,
                   "optimizer": "Adam lr 5e-4, cosine, clip 1.0", "augmentation": "random rotation (StepRotation)",
                   "num_workers": 0, "pns_config": PnSConfig().to_dict(), "smoke": args.smoke,
                   "epoch_time": "extrapolated: mean (data + step) time x batches per epoch"},
        "results": results,
        "targets": targets,
        "wall_time_s": time.perf_counter() - t_start,
    }
    payload["files"] = common.write_results(args.name, payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


if __name__ == "__main__":
    main()
