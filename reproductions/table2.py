"""Table 2: LAformer, +PnS, +HD, +HD+PnS (minADE_5 / minADE_10) and the PnS improvements.

``--dataset nuscenes`` (needs ``<data_root>/v1.0-trainval``) runs all four rows on nuScenes (5 + 12
points at 2 Hz, train -> val). ``--dataset argoverse1`` (default; the data this repository ships)
runs the map-free rows; the +HD rows are marked not run (no HD map in that dataset). The paper's
PnS rows use the paper form (``PnSConfig.paper()``); the ``[extended]`` rows beside them the extended form.
"""

from __future__ import annotations

import sys
import time

from pns_reproductions.common import (
    DEFAULT_VEHICLE_BUDGET,
    EXTENDED_SUFFIX,
    Effect,
    Report,
    Variant,
    finish,
    form_effects,
    parse_args,
    percent_improvement_row,
    resolve_budget,
    run_vehicle_variants,
    vehicle_data,
    vehicle_parser,
    vehicle_setup,
    with_forms,
)
from pns_reproductions.paper_numbers import table

NUMBER = 2
METRICS = ["minADE_5", "minADE_10"]


def variants():
    return [Variant("LAformer", "LAformer"), Variant("LAformer+PnS", "LAformer+PnS", {}),
            Variant("LAformer+HD", "LAformer+HD", None, use_map=True),
            Variant("LAformer+HD+PnS", "LAformer+HD+PnS", {}, use_map=True)]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    args = parse_args(vehicle_parser(NUMBER, __doc__.splitlines()[0]), argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "laformer", DEFAULT_VEHICLE_BUDGET)
    data, data_desc, missing = vehicle_data(args, budget)
    print(f"Table 2: LAformer ± PnS ± HD on {data_desc}, {budget.describe()}", flush=True)
    standin = data is not None and data.dataset != "nuscenes"
    base_variants = variants()
    got = {r.label: r for r in run_vehicle_variants(args, NUMBER, with_forms(base_variants), budget, data,
                                                     data_desc, missing, standin)}
    rows = []
    for plain, with_pns, tag in (("LAformer", "LAformer+PnS", "map-free"), ("LAformer+HD", "LAformer+HD+PnS",
                                                                            "with HD")):
        paper_row = f"Improvement (PnS, {tag})"
        rows += [got[plain], got[with_pns], got[with_pns + EXTENDED_SUFFIX],
                 percent_improvement_row(paper_row, NUMBER, paper_row, got[plain], got[with_pns], METRICS),
                 percent_improvement_row(paper_row + EXTENDED_SUFFIX, NUMBER, paper_row, got[plain],
                                         got[with_pns + EXTENDED_SUFFIX], METRICS)]
    effects = [Effect("LAformer+PnS vs LAformer", m, "LAformer", "LAformer+PnS") for m in METRICS]
    effects += [Effect("LAformer+HD+PnS vs LAformer+HD", m, "LAformer+HD", "LAformer+HD+PnS") for m in METRICS]
    effects = form_effects(effects, base_variants)
    setup = vehicle_setup(args, NUMBER, budget, data, data_desc,
                          ours="LAformer without map (trajectories only), with PnS (paper form, and the extended "
                               "form beside it; K = 2, λ = 0.5, L2) in place of the lane-aware module, and the +HD "
                               "variants (lanes + lane-aware module) where a map exists")
    notes = ["Improvement rows are percentages, 100 · (without PnS − with PnS) / without PnS (positive = PnS better).",
             "The paper's +HD rows need lane polylines for every training sample; only nuScenes (with the map "
             "expansion) provides them at scale."]
    report = Report(NUMBER, "LAformer ± PnS ± HD map", METRICS, rows, setup, notes, effects)
    assert list(table(NUMBER).columns) == METRICS
    return finish(report, args, t0)


if __name__ == "__main__":
    sys.exit(main())
