"""``pns demo``: GATraj (or LAformer) with and without PnS on the built-in predecessor world.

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

from pns_plugin.core.errors import InputError, StateError

__all__ = ["DemoConfig", "DEMO_WORLD", "compare", "compare_seeds", "run_demo", "run_demo_cli", "FairControl",
           "fair_control_gatraj", "ABLATION_ROWS", "ablation_specs", "run_ablation"]

#: The demo's world: :class:`~pns_plugin.data.world.WorldConfig` defaults made predecessor-heavy —
#: sharp turns of any angle from 30° to 150° either way, 0.3-1.5 m ahead of the successors (long
#: post-turn stretches), 2-3 corridors per scene with most extra walkers between a successor and its
#: predecessor, a few forks, mild speed changes after the turn, few distractors, little lateral noise.
#: Measured by :func:`~pns_plugin.data.world.world_sanity` on 1,200 scenes: 36 % of the walkers turn
#: during their future; the final error of constant velocity is 3.53 m, of following the predecessors
#: (the generator's oracle) 0.81 m.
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
        backbone: ``"gatraj"`` (scene batches of the world) or ``"laformer"`` (map-free LAformer on
            the same world as one target-centric sample per agent, ``world_targets``).
        epochs: training epochs of each model (default: 20 for GATraj, 16 for LAformer).
        scenes: training scenes of the generated world (default: 1,200 for GATraj, 600 for LAformer,
            whose ~6,000 target samples make 190 steps per epoch).
        test_scenes: scenes of its test split (default: a fifth of ``scenes``).
        batch_size: scenes (GATraj, default 16) or target samples (LAformer, default 32) per batch.
        lr: Adam learning rate (cosine to ``lr / 50``).
        seed: seed of the world and of both runs.
        device: ``"auto"``, ``"cpu"``, ``"cuda"``.
        progress: tqdm progress bars.
        hidden_dim: backbone width (GATraj and LAformer publish 64; 32 here halves GATraj's step time).
        loss_weight: λ of ``L = λ·L_PnS + L_cls + L_NLL``. The paper's 0.5 balances its
            per-step-summed ``L_PnS`` (12 cross-entropies) against GATraj's per-step-averaged NLL on
            real data; on this world it let the tracing loss crowd out the trajectory loss: at 300
            steps (D = 32, an earlier variant of this world) λ = 0.5 / 0.05 / 0.01 gave minFDE_20
            0.749 / 0.664 / 0.651 against GATraj's 0.745, so the demo uses 0.01 (:class:`PnSConfig`
            keeps 0.5).
        world: ``WorldConfig`` overrides (default :data:`DEMO_WORLD`).
        no_predecessor_prob: the world's fraction of scenes with nobody past any of its turns, set on top of
            ``world`` (``None``, the default: the world's own value, :data:`DEMO_WORLD`'s 0.1); 1.0 gives a
            world without predecessors (``pns demo --no-predecessor-prob``, the dose-response of
            ``pns reproduce dose``).
        pns: further :class:`~pns_plugin.PnSConfig` settings of the PnS model.
        parallel: train the two models at the same time in two processes (the wall time halves on
            a machine with two or more cores).
        threads: torch threads per training process. 1 by default: on a small or busy CPU, more
            threads than free cores made steps 10-20x slower here (0.35 s vs 5.5 s per step).
    """

    out: str = "demo_out"
    backbone: str = "gatraj"
    epochs: int | None = None
    scenes: int | None = None
    test_scenes: int | None = None
    batch_size: int | None = None
    lr: float = 3e-3
    seed: int = 0
    device: str = "auto"
    progress: bool = True
    hidden_dim: int = 32
    loss_weight: float = 0.01
    world: dict[str, Any] | None = None
    no_predecessor_prob: float | None = None
    pns: dict[str, Any] | None = None
    parallel: bool = True
    threads: int = 1

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONE_DEFAULTS:
            raise InputError(f"pns demo: unknown backbone {self.backbone!r}; choose one of {sorted(BACKBONE_DEFAULTS)}")
        for name, value in BACKBONE_DEFAULTS[self.backbone].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        self._check()

    def _check(self) -> None:
        """Every numeric setting in range (a :class:`ConfigError` naming the field), before anything runs."""
        import math
        import numbers

        from pns_plugin.core.errors import ConfigError

        def integer(name: str, lo: int, optional: bool = False) -> None:
            value = getattr(self, name)
            if optional and value is None:
                return
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
                raise ConfigError(f"DemoConfig.{name} must be an integer >= {lo}, got {value!r}")

        for name in ("epochs", "scenes", "batch_size", "hidden_dim", "threads"):
            integer(name, 1)
        integer("test_scenes", 1, optional=True)
        integer("seed", 0)
        p = self.no_predecessor_prob
        if p is not None and (isinstance(p, bool) or not isinstance(p, numbers.Real) or not 0 <= p <= 1):
            raise ConfigError(f"DemoConfig.no_predecessor_prob must be a number in [0, 1] (or None), got {p!r}")
        for name, positive in (("lr", True), ("loss_weight", False)):
            value = getattr(self, name)
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value < 0 or (positive and value == 0):
                raise ConfigError(f"DemoConfig.{name} must be a finite number {'>' if positive else '>='} 0, "
                                  f"got {value!r}")

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        return cls(**{"epochs": 2, "scenes": 160, **overrides})


#: Per-backbone defaults of :class:`DemoConfig` (both about 4 minutes on a 2-core CPU).
BACKBONE_DEFAULTS: dict[str, dict[str, Any]] = {
    "gatraj": {"epochs": 20, "scenes": 1200, "batch_size": 16},
    "laformer": {"epochs": 16, "scenes": 600, "batch_size": 32},
}


def _runs(cfg: DemoConfig):
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.models import ModelSpec

    world = {**(DEMO_WORLD if cfg.world is None else cfg.world), "num_scenes": cfg.scenes}
    if cfg.no_predecessor_prob is not None:
        world["no_predecessor_prob"] = float(cfg.no_predecessor_prob)
    dataset = "world" if cfg.backbone == "gatraj" else "world_targets"
    data = DataSpec(dataset, None, batch_size=cfg.batch_size, world=world, eval_scenes=cfg.test_scenes,
                    seed=cfg.seed)
    train = TrainConfig(epochs=cfg.epochs, lr=cfg.lr, eta_min=cfg.lr / 50, clip=1.0, seed=cfg.seed,
                        device=cfg.device, progress=cfg.progress, threads=cfg.threads)
    kwargs = {"obs_len": 8, "pred_len": 12, "num_modes": 20, "hidden_dim": cfg.hidden_dim}
    pns = PnSConfig(**{"loss_weight": cfg.loss_weight, **(cfg.pns or {})})
    name = {"gatraj": "GATraj", "laformer": "LAformer"}[cfg.backbone]
    return data, train, {
        name: ModelSpec(cfg.backbone, kwargs, None),
        f"{name}+PnS": ModelSpec(cfg.backbone, kwargs, pns.to_dict()),
    }


def _pick_agent(world) -> tuple[int, int]:
    """``(scene, agent in scene)`` of a successor that turns in its future and has predecessors."""
    for scene in range(world.num_windows):
        a, b = int(world.offsets[scene]), int(world.offsets[scene + 1])
        if not world.has_predecessor[scene] or b - a < 4:
            continue
        for i in range(a, b):
            if world.turn_in_future[i] and (world.predecessor_ids[i] >= 0).all():
                return scene, i - a
    return 0, 0


def _figure_batch(data, test_loader, world) -> tuple[Any, int]:
    """One test batch to draw and the row of its successor (a GATraj scene, or a LAformer sample)."""
    scene, agent = _pick_agent(world)
    if data.dataset == "world":
        return test_loader.collate_fn([test_loader.dataset[scene]]), agent
    return test_loader.collate_fn([test_loader.dataset[int(world.offsets[scene]) + agent]]), 0


def _view(batch, succ: int) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor, int]:
    """``(obs [A, T_h, 2], future [A, T_f, 2], successor row, origin [2], pool offset)`` of the drawn scene.

    A scene batch is drawn as it is (its candidate pool is its agent rows); a target-centric sample
    (row 0 the target, frame of the target) draws its valid agents, with only the target's future
    known, and its agent ``r`` is candidate ``succ · A + r`` of the flattened pool."""
    if hasattr(batch, "obs"):
        return batch.obs.cpu(), batch.future.cpu(), succ, batch.current[succ].cpu(), 0
    keep = batch.agent_mask[0].any(-1).cpu()
    obs = batch.agents[0].cpu()[keep]
    future = torch.zeros(obs.shape[0], batch.future.shape[1], 2)
    future[0] = batch.future[0].cpu()
    return obs, future, 0, torch.zeros(2), succ * batch.agents.shape[1]


@torch.no_grad()
def _figures(models: dict, histories: dict, batch, succ: int, out: Path) -> list[str]:
    from pns_plugin.apps import viz
    from pns_plugin.attach import is_attached, pns_output

    written = []
    fig, axes = viz.new_figure(ncols=len(models), size=(6.5, 6.5))
    heat = None
    obs, future, row, origin, offset = _view(batch, succ)
    for ax, (name, model) in zip(axes, models.items()):
        model.eval()
        device = next(model.parameters()).device
        out_ = model(batch.to(device))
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
                        best[c - offset] = max(best.get(c - offset, 0.0), float(top_p[t, k]))
            preds = sorted(best.items(), key=lambda x: -x[1])[:3]
            mask = trace.edges.successor_index == succ
            cand = trace.edges.candidate_index[mask].cpu()
            labels = trace.labels[succ].cpu() if trace.labels is not None else None
            rows = {int(e): r for r, e in enumerate(mask.nonzero().flatten().tolist())}
            true_rows = [rows.get(int(e), -1) if int(e) >= 0 else -1 for e in labels] if labels is not None else None
            heat = (name, trace.probs[mask].cpu(), [f"#{int(c) - offset}" for c in cand], true_rows)
        err = (modes - future[row]).norm(dim=-1)
        viz.plot_scene(ax, obs, future, row, modes, probs, preds,
                       title=f"{name}: minFDE20 {float(err[:, -1].min()):.2f} m")
    written.append(viz.save_figure(fig, out / "scene_predictions.png"))
    if heat is not None:
        fig, ax = viz.new_figure(size=(8, 4.5))
        viz.plot_predecessor_heatmap(ax, heat[1], heat[2], heat[3],
                                     title=f"{heat[0]}: predecessor probability of agent #{row} per future step")
        written.append(viz.save_figure(fig, out / "predecessor_heatmap.png"))
    fig, axes = viz.new_figure(ncols=2, size=(6, 4.2))
    viz.plot_training_curves(axes[0], histories, key="loss", title="training loss (incl. λ·L_PnS)")
    viz.plot_training_curves(axes[1], histories, key="reg", title="NLL of the best mode")
    written.append(viz.save_figure(fig, out / "training_curves.png"))
    return written


def _train_one(name: str, data, spec, train, out: str) -> dict[str, Any]:
    """One model of the comparison (a top-level function, so a worker process can run it)."""
    from pns_plugin.engine.run import run_training

    t0 = time.perf_counter()
    res = run_training(data, spec, train, Path(out) / name.replace("+", "_"), ks=(20, 1))
    res["wall_time_s"] = round(time.perf_counter() - t0, 1)
    res["spec"] = spec
    return res


def _run_jobs(jobs: list[tuple], workers: int) -> list[dict[str, Any]]:
    """``_train_one(*job)`` for every job, in ``workers`` spawned processes (``0``: in this one).

    Returns the results in the order of ``jobs``."""
    if workers <= 0:
        return [_train_one(*job) for job in jobs]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_train_one, *job) for job in jobs]
        return [future.result() for future in futures]


def compare(cfg: DemoConfig, verbose: bool = True) -> dict[str, Any]:
    """Train the backbone with and without PnS with the same seed, data and budget; results by name.

    With ``cfg.parallel`` the two trainings run at the same time in two worker processes (the
    PnS one shows the progress bar); each is seeded identically, so the results equal those
    of two sequential runs.

    Returns:
        ``{"GATraj": res, "GATraj+PnS": res}`` (``"LAformer"``, ``"LAformer+PnS"``) with ``res`` from
        :func:`pns_plugin.engine.run.run_training` plus ``wall_time_s``.
    """
    from dataclasses import replace

    data, train, specs = _runs(cfg)
    if verbose:
        mode = "in parallel" if cfg.parallel else "one after the other"
        unit = "scenes" if data.dataset == "world" else "target samples"
        print(f"training {' and '.join(specs)} {mode} on the predecessor world ({cfg.scenes} scenes, "
              f"{cfg.epochs} epochs, batches of {cfg.batch_size} {unit}) ...", flush=True)
        print(f"PnS form: {DEMO_PNS_FORM}, λ = {cfg.loss_weight} (`pns demo --ablation` adds the paper form at the "
              f"paper's λ = {PAPER_LOSS_WEIGHT} and at λ = {cfg.loss_weight}, its earlier flat reading and a fair "
              "control)", flush=True)
    # in parallel only the PnS run draws progress bars (two bars on one terminal would interleave)
    quiet = replace(train, progress=False) if cfg.parallel else train
    jobs = [(name, data, spec, train if spec.pns is not None else quiet, cfg.out) for name, spec in specs.items()]
    results = dict(zip(specs, _run_jobs(jobs, 2 if cfg.parallel else 0)))
    if verbose and cfg.parallel:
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

    keyed = []
    for seed in seeds:
        data, train, specs = _runs(replace(cfg, seed=seed))
        train = replace(train, progress=False)
        keyed += [((seed, name), (name, data, spec, train, str(Path(cfg.out) / f"seed{seed}")))
                  for name, spec in specs.items()]
    # the slower PnS runs first, so that the pool's queues end at about the same time
    keyed.sort(key=lambda item: item[1][2].pns is None)
    results: dict[int, dict[str, Any]] = {seed: {} for seed in seeds}
    for (seed, name), res in zip((key for key, _ in keyed), _run_jobs([job for _, job in keyed], workers)):
        results[seed][name] = res
    return results


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """Train both models, evaluate, write ``metrics.json``, checkpoints and figures; return the results.

    ``cfg.out`` is locked for the whole demo (:mod:`pns_plugin.utils.run_lock`): a second demo on the same
    folder is refused, naming this one."""
    from pns_plugin.utils.run_lock import run_lock

    out = Path(cfg.out)
    with run_lock(out):
        return _run_demo(cfg, out)


def _run_demo(cfg: DemoConfig, out: Path) -> dict[str, Any]:
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.world.entries import world_split
    from pns_plugin.engine.checkpoint import load_checkpoint_file
    from pns_plugin.engine.models import build_model
    from pns_plugin.engine.runtime import resolve_device

    t_all = time.perf_counter()
    results = compare(cfg)
    models, histories = {}, {}
    for name, res in results.items():
        histories[name] = res["history"]
        model = build_model(res["spec"])
        model.load_state_dict(load_checkpoint_file(res["checkpoint"])["model"])
        models[name] = model.to(resolve_device(cfg.device))
    data, _, specs = _runs(cfg)
    base_name, pns_name = specs
    torch.set_num_threads(cfg.threads)
    test_loader = build_loader(data, "test", train=False, progress=False)
    # the test world itself: a scene loader keeps it, the target-sample loader only has its samples
    world = getattr(test_loader, "windows", None)
    if world is None:
        world = world_split(data, "test")
    batch, succ = _figure_batch(data, test_loader, world)
    figures = _figures(models, histories, batch, succ, out)

    base, pns = results[base_name]["eval"], results[pns_name]["eval"]
    from pns_plugin.engine.probe import trivial_tracers

    tracers = trivial_tracers(data, "test", specs[pns_name].pns)  # beside the tracing accuracy
    keys = ["minADE_20", "minFDE_20", "minADE_1", "minFDE_1"]
    improvement = {k: 100.0 * (base[k] - pns[k]) / base[k] for k in keys}
    summary = {
        "backbone": cfg.backbone,
        "world": {"train_scenes": cfg.scenes, "test_scenes": world.num_windows,
                  "test_agents": int(base["num_agents"]), "seed": cfg.seed, "dataset": data.dataset},
        "budget": {"epochs": cfg.epochs, "batch_size": cfg.batch_size, "lr": cfg.lr, "hidden_dim": cfg.hidden_dim,
                   "loss_weight": cfg.loss_weight,
                   "steps": results[base_name]["history"][-1]["step"], "device": str(resolve_device(cfg.device)),
                   "wall_time_s": {k: v["wall_time_s"] for k, v in results.items()},
                   "parallel": cfg.parallel, "threads_per_process": cfg.threads,
                   "total_wall_time_s": round(time.perf_counter() - t_all, 1)},
        "metrics": {k: v["eval"] for k, v in results.items()},
        "improvement_percent": improvement,
        "trivial_tracers": tracers,
        "figures": figures,
        "pns_form": "extended",
        "checkpoints": {k: v["checkpoint"] for k, v in results.items()},
        "world_overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in data.world.items()},
    }
    from pns_plugin.utils.atomic import atomic_write_bytes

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
    from pns_plugin.engine.probe import TRACER_KEYS

    tracers = summary.get("trivial_tracers") or {}
    if tracers:
        print("trivial tracers against the same Eq. 8 labels: "
              + "; ".join(f"{name} {100 * tracers[key]:.1f} %" for key, name in TRACER_KEYS.items() if key in tracers))
    b = summary["budget"]
    unit = "scenes" if summary["world"]["dataset"] == "world" else "target samples"
    walls = ", ".join(f"{name} {t:.0f} s" for name, t in b["wall_time_s"].items())
    print(f"\nbudget: {b['epochs']} epochs x {b['steps'] // max(b['epochs'], 1)} steps of {b['batch_size']} {unit}, "
          f"D = {b['hidden_dim']}, λ = {b['loss_weight']}, {b['device']}, wall time {b['total_wall_time_s']:.0f} s "
          f"({walls})")
    dirs = " and ".join(f"{out}/{name.replace('+', '_')}" for name in m)
    print(f"outputs: {out}/metrics.json, figures {', '.join(Path(f).name for f in summary['figures'])}, "
          f"checkpoints in {dirs}")
    if summary["backbone"] == "gatraj":
        print("the same on real data: pns train --backbone gatraj --dataset eth_ucy --subset zara2 --epochs 20 "
              "--out runs/zara2_pns   (and --no-pns for the baseline; then pns eval runs/zara2_pns/last.pt)")
    else:
        print("the same on real data: pns train --backbone laformer --dataset argoverse1 --rate-hz 2 --num-modes 10 "
              "--epochs 10 --out runs/av1_pns   (and --no-pns for the baseline; then pns eval runs/av1_pns/last.pt)")


def run_demo_cli(args) -> int:
    overrides = {"out": args.out, "backbone": args.backbone, "seed": args.seed, "device": args.device,
                 "progress": args.progress, "parallel": not args.sequential, "threads": args.threads}
    for name in ("epochs", "scenes", "hidden_dim", "loss_weight", "no_predecessor_prob"):
        if getattr(args, name, None) is not None:
            overrides[name] = getattr(args, name)
    cfg = DemoConfig.quick(**overrides) if args.quick else DemoConfig(**overrides)
    if getattr(args, "ablation", False):
        return ablation_cli(args, cfg)
    run_demo(cfg)
    return 0


# ---------------------------------------------------------------------------------------------------- ablation
#: What plain ``pns demo`` runs: ``PnSConfig(loss_weight=λ)``, the extended form (relative trace, step
#: embedding, attention pooling, residual fusion, the context also added to GATraj's ``x_encoded``).
DEMO_PNS_FORM = "extended (PnSConfig() defaults with the demo's λ)"
#: The backbone name of the fair control in the model registry (registered where it is trained).
CONTROL_BACKBONE = "gatraj_fair_control"
#: The rows of ``pns demo --ablation``, in order.
#: The paper form runs at the paper's λ = 0.5 and at the demo's λ (0.01) as a second row; ``paper_flat`` (the
#: earlier reading of the paper) and the extended form at the demo's λ.
ABLATION_ROWS = ("GATraj", "GATraj + fair control", "GATraj+PnS (paper form)", "GATraj+PnS (paper form, demo λ)",
                 "GATraj+PnS (paper_flat)", "GATraj+PnS (extended)", "GATraj+PnS (extended, λ = 0)")
#: λ of the paper form's first row: the paper's value.
PAPER_LOSS_WEIGHT = 0.5


class FairControl(torch.nn.Module):
    """The demo's fair control: GATraj given the extended PnS form's extra inputs, without any tracing.

    Each agent gets what the extended form feeds its tracer — every neighbour's encoding ``h_j`` plus the
    embedding of the neighbour's observed trace seen from the agent (the same
    :class:`~pns_plugin.core.geometry.RelativeTraceEncoder`) — but pooled by a plain mean over the
    neighbours (a token MLP first; a learned vector when there is none): no attention over candidates,
    no top-K, no predecessor labels, no tracing loss. The pooled context enters the decoder as PnS's does,
    ``h + MLP([h, context])`` (:class:`~pns_plugin.core.aggregate.PredecessorFusion`), and the same change
    is added to ``x_encoded``, the path into the 20 mode embeddings that the GATraj adapter uses.

    Installed on a plain GATraj by :func:`fair_control_gatraj` through forward hooks (the backbone is
    unchanged); the captured batch and graph live only for the duration of one forward pass.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        from pns_plugin.core.aggregate import PredecessorFusion
        from pns_plugin.core.geometry import RelativeTraceEncoder
        from pns_plugin.core.tracer import mlp

        self.trace_encoder = RelativeTraceEncoder(dim)
        self.token = mlp(dim, dim, dim)
        self.empty = torch.nn.Parameter(torch.zeros(dim))
        self.fusion = PredecessorFusion(dim)
        self._batch: Any = None
        self._edges: Any = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        from pns_plugin.core.tracer import reset_mlp

        self.trace_encoder.reset_parameters()
        reset_mlp(self.token)
        torch.nn.init.normal_(self.empty, std=0.02)
        self.fusion.reset_parameters()

    def context(self, h: torch.Tensor, edge_index: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """``[N, D]``: the mean over each agent's neighbours of ``MLP(h_j + trace_ij)``."""
        from pns_plugin.core.edges import CandidateEdges

        n = h.shape[0]
        # PyG convention: edge_index[0] = neighbour j, edge_index[1] = receiver i (the successor)
        edges = CandidateEdges(edge_index[1], edge_index[0], n, n)
        tokens = self.token(h[edge_index[0]] + self.trace_encoder(edges, obs, obs))
        pooled = torch.zeros_like(h).index_add_(0, edge_index[1], tokens)
        count = torch.zeros(n, dtype=h.dtype, device=h.device).index_add_(
            0, edge_index[1], torch.ones(edge_index.shape[1], dtype=h.dtype, device=h.device))
        mean = pooled / count.clamp(min=1.0)[:, None]
        return torch.where(count[:, None] > 0, mean, self.empty.expand_as(mean))

    # hooks (see fair_control_gatraj)
    def _model_pre(self, module, args, kwargs):
        self._batch = args[0] if args else kwargs.get("batch")

    def _model_post(self, module, args, output):
        self._batch = self._edges = None

    def _graph_post(self, module, args, output):
        self._edges = output

    def _decoder_pre(self, module, args, kwargs):
        if self._batch is None or self._edges is None:
            raise StateError("FairControl: the decoder ran outside a GATraj forward pass")
        names = ("h", "c", "x_encoded")
        values = {**dict(zip(names, args)), **kwargs}
        h = values["h"]
        fused = self.fusion(h, self.context(h, self._edges, self._batch.obs))
        values["x_encoded"] = values["x_encoded"] + (fused - h)
        values["h"] = fused
        return (), values


def fair_control_gatraj(**kwargs: Any) -> torch.nn.Module:
    """A GATraj (``kwargs`` as for :class:`pns_backbones.gatraj.GATraj`) with :class:`FairControl` installed
    as ``model.fair_control`` (so its parameters train and are saved with the model)."""
    from pns_backbones.gatraj import GATraj

    model = GATraj(**kwargs)
    control = FairControl(model.hidden_dim)
    model.fair_control = control
    model.register_forward_pre_hook(control._model_pre, with_kwargs=True)
    model.register_forward_hook(control._model_post)
    model.graph.register_forward_hook(control._graph_post)
    model.decoder.register_forward_pre_hook(control._decoder_pre, with_kwargs=True)
    return model


def _register_control() -> None:
    from pns_plugin.engine.models import BACKBONES, register_backbone

    if CONTROL_BACKBONE not in BACKBONES:
        register_backbone(CONTROL_BACKBONE, "pns_plugin.apps.demo:fair_control_gatraj")


def ablation_specs(cfg: DemoConfig) -> tuple[Any, Any, dict[str, Any], dict[str, str]]:
    """``(data, train, {row: ModelSpec}, {row: why not run})`` of the ablation for ``cfg`` (GATraj only)."""
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.engine.models import ModelSpec

    if cfg.backbone != "gatraj":
        raise InputError("pns demo --ablation runs on GATraj (the fair control is built for its scene graph)")
    data, train, specs = _runs(cfg)
    base = specs["GATraj"]
    extra = dict(cfg.pns or {})
    out = {ABLATION_ROWS[0]: base, ABLATION_ROWS[1]: ModelSpec(CONTROL_BACKBONE, dict(base.kwargs), None)}
    missing: dict[str, str] = {}
    configs = (
        PnSConfig.paper(**{"loss_weight": PAPER_LOSS_WEIGHT, **extra}),
        PnSConfig.paper(**{"loss_weight": cfg.loss_weight, **extra}),
        PnSConfig.paper_flat(**{"loss_weight": cfg.loss_weight, **extra}),
        PnSConfig(**{"loss_weight": cfg.loss_weight, **extra}),
        PnSConfig(**{**extra, "loss_weight": 0.0}),
    )
    for name, pns in zip(ABLATION_ROWS[2:], configs):
        out[name] = ModelSpec("gatraj", dict(base.kwargs), pns.to_dict())
    return data, train, out, missing


def _train_ablation_one(name: str, data, spec, train, out: str) -> dict[str, Any]:
    """One ablation run (a worker process registers the fair control's backbone name first); a run with PnS
    also gets its intervention rows on the test split (:func:`pns_plugin.apps.interventions.run_interventions`:
    does the trained decoder read ``X^K``?)."""
    _register_control()
    res = _train_one(name, data, spec, train, out)
    res.pop("spec", None)
    res["model_spec"] = spec.to_dict()
    if spec.pns is not None:
        from pns_plugin.apps.interventions import run_interventions
        from pns_plugin.apps.plot_sample import load_model
        from pns_plugin.data.registry import build_loader

        model, _, _ = load_model(res["checkpoint"])
        rows = run_interventions(model, build_loader(data, "test", train=False), (20, 1), "cpu")
        res["interventions"] = {r["row"]: r["metrics"] for r in rows}
    return res


def run_ablation(cfg: DemoConfig, seeds: Sequence[int] = (0, 1, 2), workers: int = 2) -> dict[str, Any]:
    """Train every :data:`ABLATION_ROWS` configuration on the same world, budget and seeds; write
    ``<cfg.out>/ablation.json`` and return it: per row its per-seed test metrics (or why it did not run)."""
    from pns_plugin.utils.run_lock import run_lock

    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if bad or not seeds:
        raise InputError(f"pns demo --ablation: seeds must be integers >= 0, got {list(seeds)}")
    with run_lock(cfg.out):
        return _run_ablation(cfg, seeds, workers)


def _run_ablation(cfg: DemoConfig, seeds: Sequence[int], workers: int) -> dict[str, Any]:
    from dataclasses import replace

    from pns_plugin.utils.atomic import atomic_write_bytes

    t0 = time.perf_counter()
    keyed, specs_by_row, missing = [], {}, {}
    for seed in seeds:
        data, train, specs, missing = ablation_specs(replace(cfg, seed=seed))
        train = replace(train, progress=False)
        for name, spec in specs.items():
            slug = "".join(c if c.isascii() and c.isalnum() else "_" for c in name).strip("_")
            keyed.append(((seed, name), (slug, data, spec, train, str(Path(cfg.out) / f"seed{seed}"))))
            specs_by_row[name] = spec.to_dict()
    keyed.sort(key=lambda item: item[1][2].pns is None)  # the slower PnS runs first
    print(f"pns demo --ablation: {len(specs_by_row)} configurations x {len(seeds)} seeds on the predecessor world "
          f"({cfg.scenes} scenes, {cfg.epochs} epochs, D = {cfg.hidden_dim}, λ = {cfg.loss_weight}), "
          f"{len(keyed)} trainings in {workers or 1} process(es) ...", flush=True)
    if workers <= 0:
        results = [_train_ablation_one(*job) for _, job in keyed]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_train_ablation_one, *job) for _, job in keyed]
            results = [f.result() for f in futures]
    rows: dict[str, Any] = {name: {"status": "measured", "model_spec": specs_by_row[name], "per_seed": {},
                                   "wall_time_s": {}} for name in specs_by_row}
    for (seed, name), res in zip((k for k, _ in keyed), results):
        rows[name]["per_seed"][str(seed)] = res["eval"]
        rows[name]["wall_time_s"][str(seed)] = res["wall_time_s"]
        if "interventions" in res:
            rows[name].setdefault("interventions", {})[str(seed)] = res["interventions"]
    for name, reason in missing.items():
        rows[name] = {"status": reason}
    world = {"train_scenes": cfg.scenes, "test_scenes": cfg.test_scenes, "overrides": cfg.world or "DEMO_WORLD",
             "dataset": "world", "note": "the world, the initialisation and the batch order follow the seed"}
    if cfg.no_predecessor_prob is not None:  # only when set: the default ablation.json keeps its keys
        world["no_predecessor_prob"] = cfg.no_predecessor_prob
    summary = {
        "rows": {name: rows[name] for name in ABLATION_ROWS if name in rows},
        "seeds": list(seeds),
        "world": world,
        "budget": {"epochs": cfg.epochs, "batch_size": cfg.batch_size, "lr": cfg.lr, "hidden_dim": cfg.hidden_dim,
                   "loss_weight": cfg.loss_weight, "device": cfg.device, "threads_per_process": cfg.threads,
                   "workers": workers, "total_wall_time_s": round(time.perf_counter() - t0, 1)},
        "fair_control": (FairControl.__doc__ or "").split("\n\n")[0].strip(),
    }
    atomic_write_bytes(Path(cfg.out) / "ablation.json", json.dumps(summary, indent=2, default=str).encode())
    _print_ablation(summary)
    return summary


def _print_ablation(summary: dict[str, Any], keys: Sequence[str] = ("minADE_20", "minFDE_20", "minFDE_1")) -> None:
    import statistics

    rows = summary["rows"]
    base = rows.get(ABLATION_ROWS[0], {}).get("per_seed", {})
    print("\n| configuration | " + " | ".join(f"{k} (mean ± std)" for k in keys) + " | minFDE_20 change vs "
          "GATraj, per seed |")
    print("|---|" + "---|" * (len(keys) + 1))
    for name, row in rows.items():
        if row["status"] != "measured":
            print(f"| {name} | " + " | ".join("not run" for _ in keys) + f" | {row['status']} |")
            continue
        cells = []
        for k in keys:
            values = [m[k] for m in row["per_seed"].values()]
            sd = statistics.stdev(values) if len(values) > 1 else float("nan")
            cells.append(f"{statistics.fmean(values):.3f} ± {sd:.3f}")
        change = [100 * (row["per_seed"][s]["minFDE_20"] - base[s]["minFDE_20"]) / base[s]["minFDE_20"]
                  for s in row["per_seed"] if s in base]
        print(f"| {name} | " + " | ".join(cells) + " | " + ", ".join(f"{c:+.1f} %" for c in change) + " |")
    with_rows = {name: row["interventions"] for name, row in rows.items() if row.get("interventions")}
    if with_rows:
        from pns_plugin.apps.interventions import INTERVENTION_ROWS

        print("\nDoes the decoder read X^K? minFDE_20 (mean over seeds) when X^K is changed at test time:")
        print("| configuration | " + " | ".join(label for label, _ in INTERVENTION_ROWS) + " |")
        print("|---|" + "---|" * len(INTERVENTION_ROWS))
        for name, per_seed in with_rows.items():
            cells = [statistics.fmean(seed_rows[label]["minFDE_20"] for seed_rows in per_seed.values())
                     for label, _ in INTERVENTION_ROWS]
            print(f"| {name} | " + " | ".join(f"{c:.4f}" for c in cells) + " |")
    b = summary["budget"]
    print(f"\n{len(summary['seeds'])} seeds, {b['epochs']} epochs, D = {b['hidden_dim']}, λ = {b['loss_weight']}; "
          f"wall time {b['total_wall_time_s']:.0f} s")


def ablation_cli(args, cfg: DemoConfig) -> int:
    """``pns demo --ablation [--seeds ...] [--smoke]``: the ablation, then its effects recorded by
    ``pns reproduce demo --from <out>/ablation.json`` (through the ``pns_plugin.commands`` entry point, so the
    library never imports the reproductions) when that command is installed."""
    from dataclasses import replace

    seeds = tuple(getattr(args, "seeds", None) or (0, 1, 2))
    if getattr(args, "smoke", False):
        cfg = replace(cfg, **ABLATION_SMOKE)
    run_ablation(cfg, seeds, workers=0 if args.sequential else 2)
    import importlib.metadata

    commands = {ep.name: ep for ep in importlib.metadata.entry_points(group="pns_plugin.commands")}
    if "reproduce" not in commands:
        print("effects not recorded: `pns reproduce` is not installed")
        return 0
    argv = ["demo", "--from", str(Path(cfg.out) / "ablation.json")]
    if getattr(args, "smoke", False):  # smoke effects stay beside the runs, never in the shipped results
        argv += ["--smoke", "--out", str(Path(cfg.out) / "results")]
    try:
        return int(commands["reproduce"].load()(argv) or 0)
    except SystemExit as exc:  # a dirty tree: the results folder is not written
        print(f"effects not recorded in effects.json (exit {exc.code}); once committed, run: pns reproduce demo "
              f"--from {Path(cfg.out) / 'ablation.json'}")
        return 0


#: ``--smoke``: every ablation path in seconds (a tiny world, one epoch).
ABLATION_SMOKE = {"scenes": 24, "test_scenes": 8, "epochs": 1, "batch_size": 8, "hidden_dim": 16}
