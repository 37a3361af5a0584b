"""Table 1: GATraj vs GATraj+PnS on ETH/UCY (minADE_20 / minFDE_20 per held-out subset, and the improvement).

Runs GATraj and GATraj+PnS (paper defaults K = 2, λ = 0.5, L2) on each selected subset's leave-one-out
split, evaluates on its test scene with best-of-20, and prints paper vs measured. ``--protocol gatraj``
(default) reads the SR-LSTM files with GATraj's windowing; ``--protocol sgan`` the Social-GAN split
(single-agent windows dropped, as Social-GAN's loader does).
"""

from __future__ import annotations

import sys
import time

from pns_reproductions.common import (
    Budget,
    Effect,
    Measurement,
    Report,
    Row,
    base_setup,
    data_root_or_none,
    eth_ucy_available,
    finish,
    make_parser,
    measure,
    parse_args,
    percent_improvement_row,
    resolve_budget,
)
from pns_reproductions.paper_numbers import ETH_UCY_SUBSETS, table

NUMBER = 1
DEFAULT_BUDGET = Budget("default", epochs=4, max_steps_per_epoch=50, batch_size=16)
DEFAULT_SUBSETS = ("zara2", "hotel")
SMOKE_SUBSETS = ("hotel",)
MODELS = ("GATraj", "GATraj+PnS")
KS = (20, 1)


def build_parser():
    p = make_parser(NUMBER, __doc__.splitlines()[0])
    add_eth_args(p)
    return p


def add_eth_args(p) -> None:
    p.add_argument("--subsets", nargs="+", default=None, choices=[*ETH_UCY_SUBSETS, "all"],
                   help=f"held-out subsets (default {' '.join(DEFAULT_SUBSETS)}; all five with --paper-budget)")
    p.add_argument("--protocol", default="gatraj", choices=["gatraj", "sgan"], help="ETH/UCY protocol")


def selected_subsets(args) -> tuple[str, ...]:
    if args.subsets:
        return ETH_UCY_SUBSETS if "all" in args.subsets else tuple(s for s in ETH_UCY_SUBSETS if s in args.subsets)
    if args.smoke:
        return SMOKE_SUBSETS
    return ETH_UCY_SUBSETS if getattr(args, "paper_budget", False) else DEFAULT_SUBSETS


def gatraj_spec(pns: bool):
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.engine.models import ModelSpec

    return ModelSpec("gatraj", dict(hidden_dim=64, num_modes=20, obs_len=8, pred_len=12),
                     PnSConfig().to_dict() if pns else None)


def eth_spec(args, subset: str, budget: Budget):
    from pns_plugin.data.spec import DataSpec

    root = data_root_or_none(args.data_root)
    return DataSpec("eth_ucy", subset, args.protocol, str(root) if root else None, batch_size=budget.batch_size,
                    min_agents=2 if args.protocol == "sgan" else 1)


def measure_eth(args, budget: Budget, subsets, models=MODELS) -> dict[tuple[str, str], Measurement | str]:
    """``{(model, subset): Measurement or "not run: ..."}`` for the selected subsets."""
    root = data_root_or_none(args.data_root)
    missing = eth_ucy_available(root, args.protocol)
    out: dict[tuple[str, str], Measurement | str] = {}
    for subset in subsets:
        for model in models:
            if missing:
                out[(model, subset)] = missing
                continue
            m = measure(eth_spec(args, subset, budget), gatraj_spec(model.endswith("+PnS")), budget, args, KS,
                        "gatraj", dataset_label=f"eth_ucy/{subset} ({args.protocol} protocol)")
            out[(model, subset)] = m.prefixed(f"{subset}:")
    return out


def run(args) -> Report:
    t0 = time.perf_counter()
    budget = resolve_budget(args, "gatraj", DEFAULT_BUDGET)
    subsets = selected_subsets(args)
    print(f"Table 1: GATraj ± PnS on ETH/UCY {', '.join(subsets)} ({args.protocol} protocol), {budget.describe()}",
          flush=True)
    results = measure_eth(args, budget, subsets)
    rows: list[Row] = []
    effects: list[Effect] = []
    for subset in ETH_UCY_SUBSETS:
        metrics = [f"{subset}:minADE_20", f"{subset}:minFDE_20"]
        if subset not in subsets:
            reason = ("not run: subset not selected (this budget runs " + ", ".join(subsets) +
                      "; --subsets all or --paper-budget runs all five)")
            for model in (*MODELS, "Improvement"):
                rows.append(Row(f"{model} [{subset}]", NUMBER, model, reason, metrics=metrics))
            continue
        got = {m: results[(m, subset)] for m in MODELS}
        for model in MODELS:
            value = got[model]
            if isinstance(value, str):
                rows.append(Row(f"{model} [{subset}]", NUMBER, model, value, metrics=metrics))
            else:
                rows.append(Row(f"{model} [{subset}]", NUMBER, model, "measured", value, metrics=metrics))
        if all(isinstance(v, Measurement) for v in got.values()):
            rows.append(percent_improvement_row(f"Improvement [{subset}]", NUMBER, "Improvement", rows[-2],
                                                rows[-1], metrics))
            for metric in metrics:
                effects.append(Effect(f"GATraj+PnS vs GATraj [{subset}]", metric, f"GATraj [{subset}]",
                                      f"GATraj+PnS [{subset}]"))
        else:
            rows.append(Row(f"Improvement [{subset}]", NUMBER, "Improvement", "not run: needs both rows",
                            metrics=metrics))
    info = table(NUMBER)
    setup = base_setup(args, budget, number=NUMBER,
                       ours="GATraj and GATraj+PnS (K = 2, λ = 0.5, φ = L2), trained from scratch per subset",
                       dataset=f"ETH/UCY, {args.protocol} protocol, leave-one-out, test scene = held-out subset",
                       protocol=info.protocol + "; best-of-20 per agent (ADE and FDE minimised independently)",
                       subsets=list(subsets))
    notes = [
        "Improvement rows are percentages, 100 · (GATraj − GATraj+PnS) / GATraj (positive = PnS better); the paper "
        "prints '-' where it saw no improvement.",
        "The paper trains GATraj for 1000 epochs per subset on 8 GPUs; this budget is a tiny fraction of that, so "
        "absolute errors are far above the paper's. The comparison that matters is the direction of the PnS effect.",
        "Every non-smoke number in the measured columns was produced by this run (or an identical cached run); "
        "none is copied from the paper.",
    ]
    report = Report(NUMBER, "GATraj vs GATraj+PnS on ETH/UCY", list(info.columns), rows, setup, notes, effects)
    report.wall_s = time.perf_counter() - t0
    return report


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    args = parse_args(build_parser(), argv, allow_unknown)
    t0 = time.perf_counter()
    return finish(run(args), args, t0)


if __name__ == "__main__":
    sys.exit(main())
