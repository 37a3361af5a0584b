"""Table 4: LAformer+PnS (and +HD) against AgentFormer, SG-Net and LBA on nuScenes (minADE_5/10, minFDE_1).

Our rows are measured on nuScenes v1.0-mini (``nuscenes_scenarionet``: the 10 mini scenes, official
mini_train -> mini_val, 2 s + 6 s at 2 Hz, HD lane chunks), labelled "nuScenes v1.0-mini, 10 scenes":
a tiny set, never shown against the paper's trainval numbers (those are quoted, as the paper's). Where
``<data_root>/v1.0-trainval`` exists (nuscenes-devkit), the paper's own rows are measured on trainval as
well (train -> val) and shown beside the paper's numbers. ``--dataset auto`` (default) does both;
``nuscenes`` / ``nuscenes_scenarionet`` one of them; ``argoverse1`` adds the old Argoverse 1 stand-in
(2 Hz, 5 + 6 points: another dataset with half the horizon), in its own labelled group.
The literature rows are quoted from the paper.
"""

from __future__ import annotations

import argparse
import sys
import time

from pns_reproductions.budgets import Budget
from pns_reproductions.common import (
    DEFAULT_VEHICLE_BUDGET,
    Row,
    Variant,
    base_setup,
    data_root_or_none,
    finish,
    make_parser,
    parse_args,
    resolve_budget,
    run_vehicle_variants,
    vehicle_data,
    with_forms,
)
from pns_reproductions.datasets import (
    MAP_DATASETS,
    MINI_LABEL,
    SMALL_DATA_WARNING,
    dataset_budget,
    map_dataset_specs,
)
from pns_reproductions.paper_numbers import table
from pns_reproductions.vehicle import DataGroup, SeparateDataReport, add_vehicle_args, mode_models

NUMBER = 4
METRICS = ["minADE_5", "minADE_10", "minFDE_1"]
STANDIN = "Argoverse 1, 2 Hz, 5 + 6 points (NOT nuScenes)"
MINI_SUFFIX = f" [{MINI_LABEL}]"
STANDIN_SUFFIX = " [Argoverse 1 stand-in]"
DATASETS = ("auto", "nuscenes", "nuscenes_scenarionet", "argoverse1")


def ours() -> list[Variant]:
    return with_forms([Variant("LAformer+PnS", "LAformer+PnS", {}),
                       Variant("LAformer+PnS+HD", "LAformer+PnS+HD", {}, use_map=True)])


def _trainval(args, budget) -> tuple[list[Row], DataGroup]:
    nusc_args = argparse.Namespace(**{**vars(args), "dataset": "nuscenes"})
    data, desc, missing = vehicle_data(nusc_args, budget)
    print(f"Table 4: ours on {desc}{' (' + missing + ')' if missing else ''}", flush=True)
    rows = run_vehicle_variants(nusc_args, NUMBER, ours(), budget, data, desc, missing, standin=False)
    lines = [f"budget: {budget.describe()}"] + ([missing] if missing else [])
    return rows, DataGroup("nuscenes", "nuScenes v1.0-trainval (the paper's data; nuscenes-devkit): train -> val",
                           [r.label for r in rows], True, lines, {"budget": budget.to_dict()})


def _mini(args) -> tuple[list[Row], DataGroup]:
    plan = MAP_DATASETS["nuscenes_scenarionet"]
    budget = dataset_budget(args, plan.key)
    root = data_root_or_none(args.data_root)
    missing = plan.missing(root)
    data = None if missing else map_dataset_specs(plan, root, budget)[0]
    desc = f"nuscenes_scenarionet: {MINI_LABEL}"
    print(f"Table 4: ours on {desc}, {budget.describe()}" + (f" ({missing})" if missing else ""), flush=True)
    card = {"budget": budget.describe(), "dataset_size": plan.size(), "small_data": SMALL_DATA_WARNING,
            "not_the_papers_data": f"{MINI_LABEL}: NOT the paper's nuScenes trainval / test numbers"}
    rows = run_vehicle_variants(args, NUMBER, ours(), budget, data, desc, missing, standin=True, card_extra=card,
                                eval_split=plan.eval_split)
    for row in rows:
        row.label += MINI_SUFFIX
    lines = [f"data: {plan.size()} — {SMALL_DATA_WARNING}", f"protocol: {plan.protocol}",
             f"budget: {budget.describe()}"] + ([missing] if missing else [])
    return rows, DataGroup(plan.key, f"{MINI_LABEL} (nuscenes_scenarionet)", [r.label for r in rows], False, lines,
                           {"size": plan.size(), "budget": budget.to_dict(), "small_data": SMALL_DATA_WARNING})


def _standin(args, budget) -> tuple[list[Row], DataGroup]:
    av_args = argparse.Namespace(**{**vars(args), "dataset": "argoverse1"})
    data, desc, missing = vehicle_data(av_args, budget)
    print(f"Table 4: stand-in on {desc}, {budget.describe()}", flush=True)
    rows = run_vehicle_variants(av_args, NUMBER, ours()[:2], budget, data, desc, missing, standin=True)
    for row in rows:
        row.label += STANDIN_SUFFIX
    lines = [f"budget: {budget.describe()}",
             "another dataset with a 3 s instead of a 6 s horizon: shows that the pipeline runs, nothing more"]
    return rows, DataGroup("argoverse1", f"{STANDIN} (stand-in)", [r.label for r in rows], False,
                           lines + ([missing] if missing else []), {"budget": budget.to_dict()})


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    p = make_parser(NUMBER, __doc__.splitlines()[0], datasets=DATASETS, default_dataset="auto")
    add_vehicle_args(p)
    args = parse_args(p, argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "laformer", DEFAULT_VEHICLE_BUDGET)
    info = table(NUMBER)
    rows: list[Row] = []
    groups: list[DataGroup] = []
    for name, note in info.row_notes.items():
        if name in ("AgentFormer", "SG-Net"):
            rows.append(Row(name, NUMBER, name, "quoted", note=note))
    measured: list[Row] = []
    if args.dataset in ("auto", "nuscenes"):
        r, g = _trainval(args, budget)
        measured += r
        groups.append(g)
    if args.dataset in ("auto", "nuscenes_scenarionet"):
        r, g = _mini(args)
        measured += r
        groups.append(g)
    if args.dataset == "argoverse1":
        r, g = _standin(args, budget)
        measured += r
        groups.append(g)
    rows += measured
    budgets = [f"{g.key}: {Budget(**g.info['budget']).describe()}" for g in groups if "budget" in g.info]
    for name in ("P2T+LBA+HD", "LaneGCN+LBA+HD"):
        rows.append(Row(name, NUMBER, name, "quoted", note=info.row_notes[name]))
    k_rule = ("K = 10: all 10 modes; K = 5: the 5 most probable of the same 10-mode model; K = 1: the most probable "
              "mode" if mode_models(args) == "shared" else "K = 10 from a 10-mode model, K = 5 and K = 1 from a "
              "separately trained 5-mode model")
    setup = base_setup(args, budget, number=NUMBER,
                       ours="LAformer+PnS (map-free) and LAformer+PnS+HD, paper form (the [extended] rows: the "
                            "extended form), K = 2, λ = 0.5, L2",
                       dataset="; ".join(g.title for g in groups),
                       protocol=f"per dataset (below). Modes: {k_rule}; best-of-K per agent. Paper: {info.protocol}.")
    setup["budget"] = "; ".join(budgets)
    notes = ["Quoted rows are the paper's numbers for other methods: nothing of theirs is run here.",
             f"Rows marked [{MINI_LABEL}] are measured on nuScenes-mini (nuscenes_scenarionet): 8 training scenes, "
             "2 evaluation scenes (mini_val), most of whose targets are parked. They are NOT the paper's trainval / "
             "test numbers and are never shown against them.",
             "The trainval rows need <data_root>/v1.0-trainval (nuscenes-devkit); where it is missing they are "
             "'not run', never filled in.",
             "With --dataset argoverse1 the Argoverse 1 stand-in group is another dataset with a 3 s instead of a 6 s "
             "horizon: its numbers only show that the pipeline runs."]
    report = SeparateDataReport(NUMBER, "LAformer+PnS vs the literature on nuScenes", METRICS, rows, setup, notes, [],
                                standin_label=None, groups=groups,
                                paper_rows=["AgentFormer", "SG-Net", "LAformer+PnS", "P2T+LBA+HD", "LaneGCN+LBA+HD",
                                            "LAformer+PnS+HD"],
                                paper_title=f"{info.dataset} test set, full data")
    return finish(report, args, t0)


if __name__ == "__main__":
    sys.exit(main())
