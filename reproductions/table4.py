"""Table 4: LAformer+PnS (and +HD) against AgentFormer, SG-Net and LBA on nuScenes (minADE_5/10, minFDE_1).

Our rows are measured on nuScenes when ``<data_root>/v1.0-trainval`` exists. Argoverse 1 (2 Hz,
5 + 6 points) can stand in for the map-free row, but only in its own, clearly labelled column: it is
a different dataset with half the horizon. The literature rows are quoted from the paper.
``--dataset auto`` (default) does both: nuScenes where available plus the Argoverse 1 stand-in.
"""

from __future__ import annotations

import sys
import time
from argparse import Namespace

from pns_reproductions.common import (
    DEFAULT_VEHICLE_BUDGET,
    Report,
    Row,
    Variant,
    finish,
    parse_args,
    resolve_budget,
    run_vehicle_variants,
    vehicle_data,
    vehicle_parser,
    vehicle_setup,
    with_forms,
)
from pns_reproductions.paper_numbers import table

NUMBER = 4
METRICS = ["minADE_5", "minADE_10", "minFDE_1"]
STANDIN = "Argoverse 1, 2 Hz, 5 + 6 points (NOT nuScenes)"


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    args = parse_args(vehicle_parser(NUMBER, __doc__.splitlines()[0], datasets=("auto", "nuscenes", "argoverse1")),
                      argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "laformer", DEFAULT_VEHICLE_BUDGET)
    info = table(NUMBER)
    rows: list[Row] = []
    for name, note in info.row_notes.items():
        if name in ("AgentFormer", "SG-Net"):
            rows.append(Row(name, NUMBER, name, "quoted", note=note))
    ours = with_forms([Variant("LAformer+PnS", "LAformer+PnS", {}),
                       Variant("LAformer+PnS+HD", "LAformer+PnS+HD", {}, use_map=True)])
    descs = []
    nusc_data = None
    if args.dataset in ("auto", "nuscenes"):
        nusc_args = Namespace(**{**vars(args), "dataset": "nuscenes"})
        nusc_data, desc, missing = vehicle_data(nusc_args, budget)
        descs.append(desc)
        print(f"Table 4: ours on {desc}{' (' + missing + ')' if missing else ''}", flush=True)
        nusc_rows = run_vehicle_variants(nusc_args, NUMBER, ours, budget, nusc_data, desc, missing, standin=False)
    else:
        reason = "not run: --dataset argoverse1 (nuScenes not requested)"
        nusc_rows = [Row(v.label, NUMBER, v.paper_row, reason, pns_form=v.form) for v in ours]
    standin_rows: list[Row] = []
    standin_data = None
    if args.dataset in ("auto", "argoverse1"):
        av_args = Namespace(**{**vars(args), "dataset": "argoverse1"})
        standin_data, desc, missing = vehicle_data(av_args, budget)
        descs.append(desc + " (stand-in)")
        print(f"Table 4: stand-in on {desc}, {budget.describe()}", flush=True)
        standin_rows = run_vehicle_variants(av_args, NUMBER, ours[:2], budget, standin_data, desc, missing,
                                            standin=True)
        for row in standin_rows:
            row.label += " [Argoverse 1 stand-in]"
    rows += [nusc_rows[0], nusc_rows[1], *standin_rows]
    for name in ("P2T+LBA+HD", "LaneGCN+LBA+HD"):
        rows.append(Row(name, NUMBER, name, "quoted", note=info.row_notes[name]))
    rows += [nusc_rows[2], nusc_rows[3]]
    effects = []
    setup = vehicle_setup(args, NUMBER, budget, nusc_data if nusc_data is not None else standin_data,
                          "; ".join(descs),
                          ours="LAformer+PnS (map-free) and LAformer+PnS+HD, paper form (the [extended] rows: the "
                               "extended form), K = 2, λ = 0.5, L2")
    notes = ["Quoted rows are the paper's numbers for other methods: nothing of theirs is run here.",
             "The stand-in column is a different dataset (Argoverse 1) with a 3 s instead of 6 s horizon: its "
             "numbers are not comparable to the nuScenes column and are shown only to prove the pipeline runs.",
             "LAformer+PnS+HD needs an HD map: it runs only on nuScenes here."]
    report = Report(NUMBER, "LAformer+PnS vs the literature on nuScenes", METRICS, rows, setup, notes, effects,
                    standin_label=STANDIN)
    return finish(report, args, t0)


if __name__ == "__main__":
    sys.exit(main())
