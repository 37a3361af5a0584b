"""``pns experiment SPEC.toml``: a paired-seed comparison of your own, from its spec to effects with CIs and verdicts.

The spec (:mod:`pns_plugin.experiments.spec`) names the data, the arms, seeds, recipe, K and the effects; every run
is a ``pns train`` command run once through the run store (``<work-dir>/<run>``, records in ``<out>/runs``, reused
and resumed); the results folder ``<out>`` (default ``results/<name>``) gets ``<name>.md`` / ``<name>.json`` (rows,
cards, effects), ``baselines.json`` (the trivial baselines of the evaluated splits: the competence gate),
``effects.json`` (each effect's paired t CI, verdict and gate), ``effects.png`` and ``probe/`` (``pns probe`` on the
data: does it hold predecessors at all?). The effects are printed with their CIs and verdicts.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

__all__ = ["add_arguments", "run_cli", "run_experiment"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="the experiment's TOML file")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="paired seeds (default: the spec's)")
    p.add_argument("--recipe", default="default", help="the spec's recipe (budget) to train with (default: default)")
    p.add_argument("--epochs", type=int, default=None, help="override the recipe's epochs")
    p.add_argument("--out", default=None, help="results folder (default: results/<name>)")
    p.add_argument("--work-dir", default=None, help="run folders (default: runs/experiments/<name>)")
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run (default 1)")
    p.add_argument("--jobs", type=int, default=None,
                   help="training processes (default: one one-thread process per usable core on a CPU, one after the "
                        "other on a GPU; 0: one after the other, here)")
    p.add_argument("--reuse-only", action="store_true", help="train nothing: report the finished runs only")
    p.add_argument("--no-reuse", dest="reuse", action="store_false", help="retrain every run")
    p.add_argument("--no-baselines", dest="baselines", action="store_false",
                   help="no trivial baselines (and so no competence gate)")
    p.add_argument("--no-probe", dest="probe", action="store_false", help="no pns probe of the data")


def run_experiment(spec_path: str | Path, argv_namespace: argparse.Namespace) -> tuple[Path, dict]:
    """Run the experiment of ``spec_path`` with the parsed flags; returns ``(results folder, effects.json)``."""
    import os

    import torch

    from pns_plugin.experiments import spec as specs
    from pns_plugin.experiments.baselines import write_baselines
    from pns_plugin.experiments.figure import write_effects_figure
    from pns_plugin.experiments.provenance import tree_state
    from pns_plugin.experiments.report import EffectsConfig, Group, Report, setup_block, write_effects
    from pns_plugin.experiments.runner import Params, Runner
    from pns_plugin.experiments.store import RunStore, auto_workers

    args = argv_namespace
    t0 = time.perf_counter()
    e = specs.load(spec_path)
    out = Path(args.out or Path("results") / e.name)
    store = RunStore(Path(args.work_dir or Path("runs") / "experiments" / e.name), out / "runs",
                     reuse=args.reuse, code_modules=e.code)
    if args.threads:
        torch.set_num_threads(args.threads)
    data_root = args.data_root or os.environ.get("PNS_DATA_ROOT")
    params = Params(seeds=tuple(args.seeds or e.seeds), recipe=args.recipe, overrides={"epochs": args.epochs},
                    reuse_only=args.reuse_only, device=args.device, threads=args.threads or None,
                    data_root=data_root, jobs=auto_workers(args.device) if args.jobs is None else args.jobs)
    runner = Runner(e, params, store)
    rows = runner.run()
    state = tree_state(Path(spec_path).resolve().parent)
    block = runner.selected_blocks()[0]
    budget = runner.budgets.get(block.name)
    flags = [*(["--seeds", *map(str, args.seeds)] if args.seeds else []),
             *(["--recipe", args.recipe] if args.recipe != "default" else []),
             *(["--epochs", str(args.epochs)] if args.epochs else []), *(["--reuse-only"] if args.reuse_only else [])]
    command = "pns experiment " + " ".join([str(spec_path), *flags])
    setup = setup_block(params.seeds, params.device, state, command, budget=budget,
                        recipe=e.recipes.get(params.recipe),
                        extra={"ours": e.texts.get("ours", e.description), "dataset": "; ".join(
                            runner.hooks.block_data(b).description for b in runner.selected_blocks()),
                            "protocol": f"K = {', '.join(map(str, e.ks))}; best-of-K rule {e.rule}; evaluated on "
                                        f"the {block.split or e.split} split", **runner.hooks.setup()})
    metrics = list(dict.fromkeys(m for b in runner.selected_blocks() for m in runner.metrics_of(b))) or list(
        dict.fromkeys(m for s in e.effects for m in s.metrics))
    report = Report(e.table or e.name, e.title, metrics, rows, setup, None, runner.hooks.notes(), runner.effects(),
                    groups=[Group(**g) for g in runner.hooks.groups(rows)], name=e.name, heading="{title}")
    report.extra_sections += runner.hooks.sections(report)
    report.wall_s = time.perf_counter() - t0
    config = EffectsConfig(check_only=e.check_only, work_dir=str(store.work_dir))
    report.write(out, config)
    if args.baselines:
        write_baselines(out, [out / f"{e.name}.json"], progress=False, command="pns experiment " +
                        Path(spec_path).name)
        report.write(out, config)  # again: the baseline block under the table, the gate in effects.json
    effects = json.loads(write_effects(out, config=config).read_text())
    write_effects_figure(out / "effects.json")
    if args.probe:
        _probe(runner, out / "probe")
    return out, effects


def _probe(runner, out: Path) -> None:
    """``pns probe`` on the first block's data (its test split): are there predecessors to trace?"""
    from pns_plugin.apps.probe import write_probe
    from pns_plugin.engine.probe import probe

    block = runner.selected_blocks()[0]
    arm = next((a for a in runner.experiment.arms if a.pns is not None), runner.experiment.arms[0])
    data, spec, _ = runner.specs(runner.options_of(block, arm, runner.experiment.models[0], arm.forms[0], 0))
    pns = spec.pns or {}
    report = probe(data, block.split or runner.experiment.split, distance=pns.get("distance", "l2"),
                   resamples=200, seed=0)
    write_probe(report, out)
    print(f"probe ({out}): {report.to_dict()['verdict']}")


def run_cli(args: argparse.Namespace) -> int:
    out, effects = run_experiment(args.spec, args)
    entries = effects.get("effects", [])
    print(f"\n{len(entries)} effect(s) ({out / 'effects.json'}):")
    for e in entries:
        lo, hi = e["ci95"]
        gate = "" if e.get("competence_ratio") is None else f"  arm/trivial {e['competence_ratio']:.2f}"
        print(f"  {e['comparison']}  {e['metric']}  {e['relative_change_mean']:+.1f} % [{lo:+.1f}, {hi:+.1f}] "
              f"(n = {e['ci_seeds']}){gate}  {e['verdict']}")
    return 0
