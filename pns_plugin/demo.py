"""``pns demo``: GATraj vs GATraj+PnS on the built-in predecessor world, with a table and figures.

The world (:mod:`pns_plugin.data.world`) hides the bend of each corridor from a successor's own
past, while its predecessors have already turned within their observed traces. Both models are
trained with the same seed, data and budget; the demo prints minADE/minFDE at K = 20 and K = 1,
the relative improvement, the predecessor-tracing accuracy, and writes metrics, checkpoints and
PNG figures to the output folder.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

__all__ = ["DemoConfig", "DEMO_WORLD", "compare", "compare_seeds", "run_demo", "run_demo_cli"]

#: The demo's world: :class:`~pns_plugin.data.world.WorldConfig` defaults made predecessor-heavy —
#: sharp turns of any angle from 30° to 150° either way, 0.3-1.5 m ahead of the successors (long
#: post-turn stretches), 2-3 corridors per scene with most extra walkers between a successor and its
#: predecessor, a few forks, mild speed changes after the turn, few distractors, little lateral noise.
#: Two thirds of the walkers turn during their future; the rest tell where the turns go.
DEMO_WORLD = {
    "corridors_per_scene": (2, 3),
    "agents_per_corridor": (3, 5),
    "bend_angle": (30.0, 150.0),
    "turn_radius": (0.5, 1.0),
    "bend_ahead": (0.3, 1.5),
    "fork_prob": 0.1,
    "branch_speed_factor": (0.9, 1.1),
    "stream_mix": (0.1, 0.8, 0.1),
    "lateral_offset_std": (0.05, 0.15),
    "distractors": (0, 1),
    "no_predecessor_prob": 0.1,
}


@dataclass
class DemoConfig:
    """Settings of the demo (defaults: 1,500 Adam steps per model; about 4 minutes on a 2-core CPU).

    Args:
        out: output folder.
        backbone: ``"gatraj"`` (LAformer runs on vehicle data; use ``pns train`` for it).
        epochs: training epochs of each model.
        scenes: training scenes of the generated world.
        test_scenes: scenes of its test split (default: a fifth of ``scenes``).
        batch_size: scenes per batch.
        lr: Adam learning rate (cosine to ``lr / 50``).
        seed: seed of the world and of both runs.
        device: ``"auto"``, ``"cpu"``, ``"cuda"``.
        progress: tqdm progress bars.
        hidden_dim: GATraj width (64 as published; 32 here, which halves the step time).
        loss_weight: λ of ``L = λ·L_PnS + L_cls + L_NLL``. The paper's 0.5 balances its
            per-step-summed ``L_PnS`` (12 cross-entropies) against GATraj's per-step-averaged NLL on
            real data; on this world it let the tracing loss crowd out the trajectory loss: at 300
            steps (D = 32, an earlier variant of this world) λ = 0.5 / 0.05 / 0.01 gave minFDE_20
            0.749 / 0.664 / 0.651 against GATraj's 0.745, so the demo uses 0.01 (:class:`PnSConfig`
            keeps 0.5).
        world: ``WorldConfig`` overrides (default :data:`DEMO_WORLD`).
        pns: further :class:`~pns_plugin.PnSConfig` settings of the GATraj+PnS model.
        parallel: train the two models at the same time in two processes (the wall time halves on
            a machine with two or more cores).
        threads: torch threads per training process. 1 by default: on a small or busy CPU, more
            threads than free cores made steps 10-20x slower here (0.35 s vs 5.5 s per step).
    """

    out: str = "demo_out"
    backbone: str = "gatraj"
    epochs: int = 20
    scenes: int = 1200
    test_scenes: int | None = None
    batch_size: int = 16
    lr: float = 3e-3
    seed: int = 0
    device: str = "auto"
    progress: bool = True
    hidden_dim: int = 32
    loss_weight: float = 0.01
    world: dict[str, Any] | None = None
    pns: dict[str, Any] | None = None
    parallel: bool = True
    threads: int = 1

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        return cls(**{"epochs": 2, "scenes": 160, **overrides})


def _runs(cfg: DemoConfig):
    from .config import PnSConfig
    from .datasets import DataSpec
    from .models import ModelSpec
    from .training import TrainConfig

    world = {**(DEMO_WORLD if cfg.world is None else cfg.world), "num_scenes": cfg.scenes}
    data = DataSpec("world", None, batch_size=cfg.batch_size, world=world, eval_scenes=cfg.test_scenes,
                    seed=cfg.seed)
    train = TrainConfig(epochs=cfg.epochs, lr=cfg.lr, eta_min=cfg.lr / 50, clip=1.0, seed=cfg.seed,
                        device=cfg.device, progress=cfg.progress, threads=cfg.threads)
    kwargs = {"obs_len": 8, "pred_len": 12, "num_modes": 20, "hidden_dim": cfg.hidden_dim}
    pns = PnSConfig(**{"loss_weight": cfg.loss_weight, **(cfg.pns or {})})
    return data, train, {
        "GATraj": ModelSpec("gatraj", kwargs, None),
        "GATraj+PnS": ModelSpec("gatraj", kwargs, pns.to_dict()),
    }


def _pick_scene(loader) -> tuple[Any, int]:
    """A test batch and a successor in it that turns in its future and has a predecessor."""
    world = loader.dataset.windows
    candidates = [i for i in range(world.num_windows) if world.has_predecessor[i]]
    for scene in candidates:
        a, b = int(world.offsets[scene]), int(world.offsets[scene + 1])
        turning = [i for i in range(a, b) if world.turn_in_future[i] and (world.predecessor_ids[i] >= 0).all()]
        if turning and b - a >= 4:
            batch = loader.collate_fn([loader.dataset[scene]]) if hasattr(loader, "collate_fn") else None
            return batch, turning[0] - a
    return loader.collate_fn([loader.dataset[0]]), 0


@torch.no_grad()
def _figures(models: dict, histories: dict, test_loader, out: Path) -> list[str]:
    from . import viz
    from .attach import is_attached, pns_output

    batch, succ = _pick_scene(test_loader)
    written = []
    fig, axes = viz.new_figure(ncols=len(models), size=(6.5, 6.5))
    heat = None
    for ax, (name, model) in zip(axes, models.items()):
        model.eval()
        device = next(model.parameters()).device
        out_ = model(batch.to(device))
        origin = batch.current[succ]
        modes = out_["loc"][succ].cpu() + origin
        probs = out_["pi"][succ].softmax(-1).cpu()
        preds = None
        if is_attached(model):
            trace = pns_output(model)
            top = trace.top_candidates()[succ].cpu()  # [T_f, K]
            top_p = trace.top_probs[succ].cpu()
            best: dict[int, float] = {}
            for t in range(top.shape[0]):
                for k in range(top.shape[1]):
                    c = int(top[t, k])
                    if c >= 0:
                        best[c] = max(best.get(c, 0.0), float(top_p[t, k]))
            preds = sorted(best.items(), key=lambda x: -x[1])[:3]
            mask = trace.edges.successor_index == succ
            cand = trace.edges.candidate_index[mask].cpu()
            labels = trace.labels[succ].cpu() if trace.labels is not None else None
            rows = {int(e): r for r, e in enumerate(mask.nonzero().flatten().tolist())}
            true_rows = [rows.get(int(e), -1) if int(e) >= 0 else -1 for e in labels] if labels is not None else None
            heat = (trace.probs[mask].cpu(), [f"#{int(c)}" for c in cand], true_rows)
        err = (modes - batch.future[succ]).norm(dim=-1)
        viz.plot_scene(ax, batch.obs.cpu(), batch.future.cpu(), succ, modes, probs, preds,
                       title=f"{name}: minFDE20 {float(err[:, -1].min()):.2f} m")
    written.append(viz.save_figure(fig, out / "scene_predictions.png"))
    if heat is not None:
        fig, ax = viz.new_figure(size=(8, 4.5))
        viz.plot_predecessor_heatmap(ax, heat[0], heat[1], heat[2],
                                     title=f"GATraj+PnS: predecessor probability of agent #{succ} per future step")
        written.append(viz.save_figure(fig, out / "predecessor_heatmap.png"))
    fig, axes = viz.new_figure(ncols=2, size=(6, 4.2))
    viz.plot_training_curves(axes[0], histories, key="loss", title="training loss (incl. λ·L_PnS)")
    viz.plot_training_curves(axes[1], histories, key="reg", title="Laplace NLL of the best mode")
    written.append(viz.save_figure(fig, out / "training_curves.png"))
    return written


def _train_one(name: str, data, spec, train, out: str) -> dict[str, Any]:
    """One model of the comparison (a top-level function, so a worker process can run it)."""
    from .cli import run_training

    t0 = time.perf_counter()
    res = run_training(data, spec, train, Path(out) / name.replace("+", "_"), ks=(20, 1))
    res["wall_time_s"] = round(time.perf_counter() - t0, 1)
    res["spec"] = spec
    return res


def compare(cfg: DemoConfig, verbose: bool = True) -> dict[str, Any]:
    """Train GATraj and GATraj+PnS with the same seed, data and budget; their results by name.

    With ``cfg.parallel`` the two trainings run at the same time in two worker processes (the
    GATraj+PnS one shows the progress bar); each is seeded identically, so the results equal those
    of two sequential runs.

    Returns:
        ``{"GATraj": res, "GATraj+PnS": res}`` with ``res`` from :func:`pns_plugin.cli.run_training`
        plus ``wall_time_s``.
    """
    if cfg.backbone != "gatraj":
        raise SystemExit("pns demo: the predecessor world is a pedestrian world; use --backbone gatraj "
                         "(LAformer runs on vehicle data: pns train --backbone laformer --dataset argoverse1)")
    data, train, specs = _runs(cfg)
    if verbose:
        mode = "in parallel" if cfg.parallel else "one after the other"
        print(f"training {' and '.join(specs)} {mode} on the predecessor world ({cfg.scenes} scenes, "
              f"{cfg.epochs} epochs of {cfg.scenes // cfg.batch_size} steps) ...", flush=True)
    if not cfg.parallel:
        return {name: _train_one(name, data, spec, train, cfg.out) for name, spec in specs.items()}
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from dataclasses import replace

    quiet = replace(train, progress=False)
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {name: pool.submit(_train_one, name, data, spec, train if spec.pns is not None else quiet,
                                     cfg.out) for name, spec in specs.items()}
        results = {name: future.result() for name, future in futures.items()}
    if verbose:
        print("  " + ", ".join(f"{name}: {res['wall_time_s']:.0f} s" for name, res in results.items()), flush=True)
    return results


def compare_seeds(cfg: DemoConfig, seeds: Sequence[int], workers: int = 2) -> dict[int, dict[str, Any]]:
    """:func:`compare` for several seeds (world, initialisation and batch order all follow the seed).

    The ``2 · len(seeds)`` trainings share one pool of ``workers`` spawned processes (one process
    start for all of them); each run writes to ``<cfg.out>/seed<s>/<model>``. ``workers=0`` runs
    them one after the other in this process.

    Returns:
        ``{seed: {"GATraj": res, "GATraj+PnS": res}}`` as :func:`compare` returns per seed.
    """
    from dataclasses import replace

    jobs = []
    for seed in seeds:
        data, train, specs = _runs(replace(cfg, seed=seed))
        train = replace(train, progress=False)
        jobs += [(seed, name, data, spec, train, str(Path(cfg.out) / f"seed{seed}")) for name, spec in specs.items()]
    results: dict[int, dict[str, Any]] = {seed: {} for seed in seeds}
    if workers <= 0:
        for seed, name, *args in jobs:
            results[seed][name] = _train_one(name, *args)
        return results
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # the slower GATraj+PnS runs first, so that the pool's two queues end at about the same time
    jobs.sort(key=lambda job: job[3].pns is None)
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [(seed, name, pool.submit(_train_one, name, *args)) for seed, name, *args in jobs]
        for seed, name, future in futures:
            results[seed][name] = future.result()
    return results


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """Train both models, evaluate, write ``metrics.json``, checkpoints and figures; return the results."""
    from .checkpoint import load_checkpoint_file
    from .datasets import build_loader
    from .models import build_model
    from .training import resolve_device

    out = Path(cfg.out)
    t_all = time.perf_counter()
    results = compare(cfg)
    models, histories = {}, {}
    for name, res in results.items():
        histories[name] = res["history"]
        model = build_model(res["spec"])
        model.load_state_dict(load_checkpoint_file(res["checkpoint"])["model"])
        models[name] = model.to(resolve_device(cfg.device))
    data, _, _ = _runs(cfg)
    torch.set_num_threads(cfg.threads)
    test_loader = build_loader(data, "test", train=False, progress=False)
    figures = _figures(models, histories, test_loader, out)

    base, pns = results["GATraj"]["eval"], results["GATraj+PnS"]["eval"]
    keys = ["minADE_20", "minFDE_20", "minADE_1", "minFDE_1"]
    improvement = {k: 100.0 * (base[k] - pns[k]) / base[k] for k in keys}
    summary = {
        "world": {"train_scenes": cfg.scenes, "test_scenes": len(test_loader.dataset),
                  "test_agents": int(test_loader.dataset.windows.num_agents), "seed": cfg.seed},
        "budget": {"epochs": cfg.epochs, "batch_size": cfg.batch_size, "lr": cfg.lr, "hidden_dim": cfg.hidden_dim,
                   "loss_weight": cfg.loss_weight,
                   "steps": results["GATraj"]["history"][-1]["step"], "device": str(resolve_device(cfg.device)),
                   "wall_time_s": {k: v["wall_time_s"] for k, v in results.items()},
                   "parallel": cfg.parallel, "threads_per_process": cfg.threads,
                   "total_wall_time_s": round(time.perf_counter() - t_all, 1)},
        "metrics": {k: v["eval"] for k, v in results.items()},
        "improvement_percent": improvement,
        "figures": figures,
        "checkpoints": {k: v["checkpoint"] for k, v in results.items()},
        "world_overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in data.world.items()},
    }
    from .checkpoint import atomic_write_bytes

    atomic_write_bytes(out / "metrics.json", json.dumps(summary, indent=2, default=str).encode())
    _print_summary(summary, keys, out)
    return summary


def _print_summary(summary: dict[str, Any], keys: list[str], out: Path) -> None:
    m, imp = summary["metrics"], summary["improvement_percent"]
    print()
    print("| model | " + " | ".join(keys) + " | tracing acc. (Eq. 8 labels) | tracing acc. (world truth) |")
    print("|---|" + "---|" * (len(keys) + 2))
    for name, row in m.items():
        acc = row.get("pns_top1_acc")
        wacc = row.get("world_pred_acc")
        cells = [f"{row[k]:.3f}" for k in keys]
        cells += [f"{100 * acc:.1f} %" if acc is not None else "-", f"{100 * wacc:.1f} %" if wacc is not None else "-"]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("| improvement | " + " | ".join(f"{imp[k]:+.1f} %" for k in keys) + " | | |")
    b = summary["budget"]
    print(f"\nbudget: {b['epochs']} epochs x {b['steps'] // max(b['epochs'], 1)} steps of {b['batch_size']} scenes, "
          f"D = {b['hidden_dim']}, λ = {b['loss_weight']}, {b['device']}, wall time {b['total_wall_time_s']:.0f} s "
          f"(GATraj {b['wall_time_s']['GATraj']:.0f} s, GATraj+PnS {b['wall_time_s']['GATraj+PnS']:.0f} s)")
    print(f"outputs: {out}/metrics.json, figures {', '.join(Path(f).name for f in summary['figures'])}, "
          f"checkpoints in {out}/GATraj and {out}/GATraj_PnS")
    print("the same on real data: pns train --backbone gatraj --dataset eth_ucy --subset zara2 --epochs 20 "
          "--out runs/zara2_pns   (and --no-pns for the baseline; then pns eval runs/zara2_pns/last.pt)")


def run_demo_cli(args) -> int:
    overrides = {"out": args.out, "backbone": args.backbone, "seed": args.seed, "device": args.device,
                 "progress": args.progress, "parallel": not args.sequential, "threads": args.threads}
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    for name in ("scenes", "hidden_dim", "loss_weight"):
        if getattr(args, name, None) is not None:
            overrides[name] = getattr(args, name)
    cfg = DemoConfig.quick(**overrides) if args.quick else DemoConfig(**overrides)
    run_demo(cfg)
    return 0
