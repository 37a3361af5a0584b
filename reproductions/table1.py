"""Table 1: GATraj vs GATraj+PnS on ETH/UCY (minADE_20 / minFDE_20 per held-out subset, and the improvement).

The paper's rows are measured against the **published** GATraj (official interaction attention and,
where the backbone has it, the official loss reduction; see ``pns_reproductions.forms``) with PnS in the
**paper form** (``PnSConfig.paper()``, K = 2, λ = 0.5, L2); the extended form is an extra row beside it,
and ``--with-fixed`` adds our fixed-attention GATraj as another. ``--protocol gatraj`` (default) reads the
SR-LSTM files with GATraj's windowing; ``--protocol sgan`` the Social-GAN split (single-agent windows
dropped, as Social-GAN's loader does). ``pns reproduce campaign`` runs the full plan as concurrent processes.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from pns_reproductions.budgets import RECIPE_VAL_FRACTION
from pns_reproductions.common import (
    Budget,
    Effect,
    Measurement,
    NotRun,
    Report,
    Row,
    base_setup,
    data_root_or_none,
    eth_data,
    eth_ucy_available,
    finish,
    form_available,
    make_parser,
    measure,
    parse_args,
    percent_improvement_row,
    pns_config,
    published_gatraj_kwargs,
    resolve_budget,
)
from pns_reproductions.paper_numbers import ETH_UCY_SUBSETS, table

NUMBER = 1
DEFAULT_BUDGET = Budget("default", epochs=4, max_steps_per_epoch=50, batch_size=16)
DEFAULT_SUBSETS = ("zara2", "hotel")
SMOKE_SUBSETS = ("hotel",)
KS = (20, 1)


@dataclass(frozen=True)
class Model:
    """A Table 1 configuration: its row label, the paper row it reproduces, its PnS form and baseline."""

    label: str
    paper_row: str | None
    form: str | None  # None: no PnS
    published: bool = True  # the published GATraj (else our fixed attention)


BASELINE = Model("GATraj", "GATraj", None)
PNS_PAPER = Model("GATraj+PnS", "GATraj+PnS", "paper")
PNS_EXTENDED = Model("GATraj+PnS [extended]", "GATraj+PnS", "extended")
FIXED = Model("GATraj (fixed attention, ours)", None, None, published=False)
#: The campaign's and the default table's configurations (``--with-fixed`` adds :data:`FIXED`).
MODELS = (BASELINE, PNS_PAPER, PNS_EXTENDED)


def build_parser():
    p = make_parser(NUMBER, __doc__.splitlines()[0])
    add_eth_args(p)
    return p


def add_eth_args(p) -> None:
    p.add_argument("--subsets", nargs="+", default=None, choices=[*ETH_UCY_SUBSETS, "all"],
                   help=f"held-out subsets (default {' '.join(DEFAULT_SUBSETS)}; all five with --paper-budget)")
    p.add_argument("--protocol", default="gatraj", choices=["gatraj", "sgan"], help="ETH/UCY protocol")
    p.add_argument("--with-fixed", action="store_true",
                   help="also run our fixed-attention GATraj (an extra row; the paper's rows use the published one)")
    p.add_argument("--baseline-only", action="store_true",
                   help="train only the published GATraj (no PnS row): its competence against the trivial "
                        "baselines, checked before the PnS runs are spent; the PnS rows read 'not run'")
    p.add_argument("--world-standin", action="store_true",
                   help="with --smoke only: a tiny generated world in place of each ETH/UCY split (the campaign's "
                        "smoke test of its plan; never evidence)")


def selected_subsets(args) -> tuple[str, ...]:
    if args.subsets:
        return ETH_UCY_SUBSETS if "all" in args.subsets else tuple(s for s in ETH_UCY_SUBSETS if s in args.subsets)
    if args.smoke:
        return SMOKE_SUBSETS
    return ETH_UCY_SUBSETS if getattr(args, "paper_budget", False) else DEFAULT_SUBSETS


def selected_models(args) -> tuple[Model, ...]:
    forms = getattr(args, "pns_forms", None) or ("paper", "extended")
    models = [m for m in MODELS if m.form is None or (m.form in forms and not getattr(args, "baseline_only", False))]
    return tuple(models + ([FIXED] if getattr(args, "with_fixed", False) else []))


def gatraj_spec(model: Model):
    """The ``ModelSpec`` of ``model`` (as ``pns train --backbone gatraj [--published-attention] ...`` builds it)."""
    from pns_plugin.engine.models import ModelSpec

    published, _ = published_gatraj_kwargs()
    kwargs = dict(hidden_dim=64, num_modes=20, obs_len=8, pred_len=12, published_attention=False)
    if model.published:
        kwargs.update(published)
    pns = pns_config(model.form) if model.form else None
    return ModelSpec("gatraj", kwargs, None if pns is None else pns.to_dict())


def world_standin(args) -> bool:
    return bool(getattr(args, "world_standin", False) and getattr(args, "smoke", False))


def eth_spec(args, subset: str, budget: Budget):
    if world_standin(args):  # smoke only: a different tiny world per split, 12-20 training scenes
        from pns_reproductions.commands import build_specs

        scenes = 12 + 2 * ETH_UCY_SUBSETS.index(subset)
        return build_specs(["--backbone", "gatraj", "--dataset", "world", "--world-scenes", str(scenes),
                            "--batch-size", str(budget.batch_size)], data_fields={"eval_scenes": 4})[0]
    return eth_data(data_root_or_none(args.data_root), subset, args.protocol, budget.batch_size,
                    val_fraction=RECIPE_VAL_FRACTION if getattr(args, "recipe", False) else None)


def dataset_label(args, subset: str) -> str:
    if world_standin(args):
        return f"world stand-in for {subset} (smoke, NOT ETH/UCY)"
    return f"eth_ucy/{subset} ({args.protocol} protocol)"


def not_run_reason(args, model: Model) -> str | None:
    missing = None if world_standin(args) else eth_ucy_available(data_root_or_none(args.data_root), args.protocol)
    if missing:
        return missing
    if model.form is not None and not form_available(model.form):
        return "not run: PnSConfig.paper() is not available in this checkout"
    return None


def plan(args, budget: Budget, subsets, models) -> list[tuple[Model, str]]:
    """The ``(model, subset)`` pairs that can run here (the campaign trains them concurrently)."""
    return [(m, s) for s in subsets for m in models if not_run_reason(args, m) is None]


def measure_eth(args, budget: Budget, subsets, models=None) -> dict[tuple[str, str], Measurement | str]:
    """``{(row label, subset): Measurement or "not run: ..."}`` for the selected subsets."""
    models = models or selected_models(args)
    out: dict[tuple[str, str], Measurement | str] = {}
    for subset in subsets:
        for model in models:
            reason = not_run_reason(args, model)
            if reason:
                out[(model.label, subset)] = reason
                continue
            try:
                m = measure(eth_spec(args, subset, budget), gatraj_spec(model), budget, args, KS, "gatraj",
                            dataset_label=dataset_label(args, subset))
            except NotRun as exc:  # --reuse-only, and no seed of this row has a finished run
                out[(model.label, subset)] = str(exc)
                continue
            out[(model.label, subset)] = m.prefixed(f"{subset}:")
    return out


def run(args) -> Report:
    t0 = time.perf_counter()
    budget = resolve_budget(args, "gatraj", DEFAULT_BUDGET)
    subsets = selected_subsets(args)
    models = selected_models(args)
    print(f"Table 1: GATraj ± PnS on ETH/UCY {', '.join(subsets)} ({args.protocol} protocol), {budget.describe()}",
          flush=True)
    results = measure_eth(args, budget, subsets, models)
    _, baseline_note = published_gatraj_kwargs()
    rows: list[Row] = []
    effects: list[Effect] = []
    for subset in ETH_UCY_SUBSETS:
        metrics = [f"{subset}:minADE_20", f"{subset}:minFDE_20"]
        chosen = subset in subsets
        by_label: dict[str, Row] = {}
        for model in (*MODELS, FIXED):
            if not chosen:
                status = ("not run: subset not selected (this budget runs " + ", ".join(subsets) +
                          "; --subsets all or --paper-budget runs all five)")
            elif model not in models:
                status = ("not run: pass --with-fixed" if model is FIXED else
                          "not run: --baseline-only (the published GATraj's competence check)"
                          if getattr(args, "baseline_only", False) else
                          f"not run: the {model.form} form was not selected (--pns-forms)")
            else:
                value = results[(model.label, subset)]
                status = value if isinstance(value, str) else "measured"
            m = results.get((model.label, subset)) if chosen and status == "measured" else None
            card = {"baseline": baseline_note if model.published else "our fixed GATraj attention (not the published "
                                                                      "model)"}
            row = Row(f"{model.label} [{subset}]", NUMBER if model.paper_row else None, model.paper_row, status, m,
                      metrics=metrics, pns_form=model.form, extra_card=card if m is not None else {})
            by_label[model.label] = row
            rows.append(row)
        base = by_label[BASELINE.label]
        for model, tag in ((PNS_PAPER, "Improvement"), (PNS_EXTENDED, "Improvement [extended]")):
            rows.append(percent_improvement_row(f"{tag} [{subset}]", NUMBER, "Improvement", base,
                                                by_label[model.label], metrics))
            for metric in metrics:
                effects.append(Effect(f"GATraj+PnS vs GATraj [{subset}]", metric, base.label,
                                      by_label[model.label].label, split=dataset_label(args, subset)))
    info = table(NUMBER)
    setup = base_setup(args, budget, number=NUMBER,
                       ours="published GATraj vs published GATraj + PnS (paper form; the extended form beside it), "
                            "K = 2, λ = 0.5, φ = L2, trained from scratch per subset. " + baseline_note,
                       dataset=("SMOKE: a tiny generated world stands in for every split (gatraj protocol "
                                "labels only)" if world_standin(args) else
                                f"ETH/UCY, {args.protocol} protocol, leave-one-out, test scene = held-out subset"),
                       protocol=info.protocol + "; best-of-20 per agent (ADE and FDE minimised independently)",
                       subsets=list(subsets))
    notes = [
        "Improvement rows are percentages, 100 · (GATraj − GATraj+PnS) / GATraj (positive = PnS better); the paper "
        "prints '-' where it saw no improvement.",
        "The paper trains GATraj for 1000 epochs per subset on 8 GPUs; this budget is a tiny fraction of that, so "
        "absolute errors are far above the paper's unless the budget is the paper's (pns reproduce campaign).",
        "Every number in the measured columns was produced by this run (or an identical cached run at the same "
        "code version); none is copied from the paper.",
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
