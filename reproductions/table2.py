"""Table 2: LAformer, +PnS, +map, +map+PnS (minADE_5 / minADE_10): how much of a map's gain does map-free PnS recover?

``--dataset`` picks one dataset or ``all`` (default, in this order): ``nuscenes`` (v1.0-trainval, the paper's
data, where ``<data_root>/v1.0-trainval`` exists: train -> val, 5 + 12 points at 2 Hz, the paper's labels and
its numbers beside ours), then the small real sets with maps that this repository ships — ``av2_sensor``
(4 Argoverse 2 sensor logs, HD lanes), ``nuscenes_scenarionet`` (nuScenes v1.0-mini, 10 scenes, HD lane
chunks), ``argoverse2`` (``targets="all"``, HD lanes) and ``argoverse1`` (``--targets focal|all``; no HD map:
its "+map" rows use ``map="osm_navmap"``, OpenStreetMap road centre lines, and are labelled
"LAformer+road map", never "+HD"). Rows on these sets are prefixed with the dataset (``av2_sensor: LAformer+HD``)
and are never shown against the paper's numbers (which are quoted once, as the paper's).

Every PnS row runs in the paper form (``PnSConfig.paper()``) with its ``[extended]`` twin beside it. The
derived quantity **share of the map's gain recovered by PnS** is, per seed and metric,
``100 · (LAformer − LAformer+PnS) / (LAformer − LAformer+map)`` for the seeds where the map's gain
``LAformer − LAformer+map`` is positive; its mean and, from 3 such seeds, a paired-t 95 % CI over them.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from typing import Any

from pns_reproductions.common import (
    EXTENDED_SUFFIX,
    Effect,
    Row,
    Variant,
    base_setup,
    data_root_or_none,
    finish,
    form_effects,
    make_parser,
    parse_args,
    percent_improvement_row,
    run_vehicle_variants,
    vehicle_data,
    with_forms,
)
from pns_reproductions.datasets import (
    MAP_DATASETS,
    SMALL_DATA_WARNING,
    TABLE2_DATASETS,
    MapData,
    dataset_budget,
    estimated_run_seconds,
    map_dataset_specs,
    target_rule_parts,
)
from pns_reproductions.effects import InsufficientSeeds, common_seeds, paired_t_ci
from pns_reproductions.paper_numbers import table
from pns_reproductions.vehicle import DataGroup, SeparateDataReport, add_vehicle_args, mode_models

NUMBER = 2
METRICS = ["minADE_5", "minADE_10"]
#: The paper's rows, quoted once above the measured groups.
PAPER_ROWS = ["LAformer", "LAformer+PnS", "LAformer+HD", "LAformer+HD+PnS"]
#: Hypotheses of the road-map effects (the paper has no road-map rows): a map lowers the error; with a map,
#: PnS changes nothing (the paper's finding with its HD map, carried over as a hypothesis).
ROAD_MAP_EXPECTED = {"map": "decrease", "map+pns": "no change"}


def variants(plan: MapData) -> list[Variant]:
    """The four configurations of one dataset (before :func:`with_forms` adds the ``[extended]`` twins)."""
    p, m = plan.prefix, plan.map_label
    hd = m == "HD"
    return [Variant(p + "LAformer", "LAformer"),
            Variant(p + "LAformer+PnS", "LAformer+PnS", {}),
            Variant(p + f"LAformer+{m}", "LAformer+HD" if hd else None, None, use_map=True),
            Variant(p + f"LAformer+{m}+PnS", "LAformer+HD+PnS" if hd else None, {}, use_map=True)]


def target_rule(plan: MapData, targets: str = "focal", moving: float | None = None) -> str:
    """The training-target rule when it is not the dataset's default, as a suffix of the rows' dataset label.

    The label is every effect's ``split``, so a table trained on other targets (``--targets all`` on Argoverse 1,
    ``--min-target-displacement``) never shares an effect key with the default table beside it in the results
    folder. ``""`` for the defaults, so the default labels (and ``table2.json``'s effect keys) stay as they were.
    """
    parts = target_rule_parts(targets if plan.key == "argoverse1" else "focal", moving)  # only AV1 reads --targets
    return f" ({'; '.join(parts)}; evaluated on the usual targets)" if parts else ""


def effects_of(plan: MapData) -> list[Effect]:
    """PnS without and with the map, and the map's own gain, on both metrics (before :func:`form_effects`)."""
    p, m = plan.prefix, plan.map_label
    road = m != "HD"
    out = []
    for metric in METRICS:
        out.append(Effect(f"{p}LAformer+PnS vs LAformer", metric, p + "LAformer", p + "LAformer+PnS"))
    for metric in METRICS:
        out.append(Effect(f"{p}LAformer+{m}+PnS vs LAformer+{m}", metric, p + f"LAformer+{m}",
                          p + f"LAformer+{m}+PnS", expected=ROAD_MAP_EXPECTED["map+pns"] if road else None))
    for metric in METRICS:
        out.append(Effect(f"{p}LAformer+{m} vs LAformer", metric, p + "LAformer", p + f"LAformer+{m}",
                          expected=ROAD_MAP_EXPECTED["map"] if road else None))
    return out


# ------------------------------------------------------------------------------------------- recovered share
def recovered_share(base: list[float], with_pns: list[float], with_map: list[float]) -> dict[str, Any]:
    """Share (percent) of the map's gain that map-free PnS recovers, per seed (paired by position).

    ``share_s = 100 · (base_s − pns_s) / (base_s − map_s)`` where the map's gain ``base_s − map_s > 0``
    (``None`` for a seed without a positive gain: a ratio over a non-positive gain has no meaning).
    ``mean`` and ``ci95`` (paired t over the seeds with a share; ``None`` below 3 of them) are over those
    seeds; ``share_of_means`` is the same ratio of the seed means (over all seeds), for reference.
    """
    if not len(base) == len(with_pns) == len(with_map):
        raise ValueError(f"paired values need the same seeds, got {len(base)}, {len(with_pns)}, {len(with_map)}")
    map_gain = [b - m for b, m in zip(base, with_map)]
    pns_gain = [b - p for b, p in zip(base, with_pns)]
    shares = [100.0 * pg / mg if mg > 0 else None for pg, mg in zip(pns_gain, map_gain)]
    used = [s for s in shares if s is not None]
    mean = statistics.fmean(used) if used else None
    ci = None
    if len(used) >= 3:
        try:
            _, lo, hi = paired_t_ci(used)
            ci = [lo, hi]
        except InsufficientSeeds:  # pragma: no cover - guarded by the length check
            ci = None
    mean_gain = statistics.fmean(map_gain) if map_gain else 0.0
    of_means = 100.0 * statistics.fmean(pns_gain) / mean_gain if map_gain and mean_gain > 0 else None
    return {"map_gain": map_gain, "pns_gain": pns_gain, "share_percent": shares, "n": len(used),
            "seeds_without_map_gain": sum(s is None for s in shares), "mean_percent": mean, "ci95": ci,
            "share_of_means_percent": of_means}


def paper_share() -> dict[str, float | None]:
    """The paper's share (its Table 2, nuScenes, HD map), per metric, from :mod:`pns_reproductions.paper_numbers`."""
    rows = table(NUMBER).rows
    out = {}
    for metric in METRICS:
        b, p, m = rows["LAformer"][metric], rows["LAformer+PnS"][metric], rows["LAformer+HD"][metric]
        out[metric] = 100.0 * (b - p) / (b - m) if b - m > 0 else None
    return out


def share_entries(plan: MapData, rows: dict[str, Row], forms) -> list[dict[str, Any]]:
    p, m = plan.prefix, plan.map_label
    out = []
    for form in ("paper", "extended"):
        if form not in forms:
            continue
        suffix = "" if form == "paper" else EXTENDED_SUFFIX
        base, pns, mapped = rows[p + "LAformer"], rows[p + "LAformer+PnS" + suffix], rows[p + f"LAformer+{m}"]
        for metric in METRICS:
            entry: dict[str, Any] = {"dataset": plan.key, "map": m, "pns_form": form, "metric": metric,
                                     "baseline": base.label, "pns_row": pns.label, "map_row": mapped.label}
            ms = [r.measurement for r in (base, pns, mapped)]
            if any(r.status != "measured" or x is None for r, x in zip((base, pns, mapped), ms)):
                entry["status"] = "not run: needs the three rows measured"
                out.append(entry)
                continue
            paired = common_seeds(*ms)  # --map-seeds: pair on the seeds all three rows have
            if paired[0] is not ms[0]:
                entry["paired_on_seeds"] = list(paired[0].seeds)
            ms = paired
            if not ms[0].seeds:
                entry["status"] = "not comparable: the rows share no seed"
            elif any(metric not in x.per_seed for x in ms):
                entry["status"] = "not comparable: the rows lack the metric"
            else:
                entry.update(seeds=ms[0].seeds, **recovered_share(*(x.per_seed[metric] for x in ms)))
                entry["status"] = ("measured" if entry["n"] else "no share: the map lowers the error for no seed "
                                   "(its gain is not positive)")
            out.append(entry)
    return out


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:+.1f} %"


def share_markdown(entries: list[dict[str, Any]]) -> str:
    paper = paper_share()
    lines = ["Share = 100 · (LAformer − LAformer+PnS) / (LAformer − LAformer+map) per seed, for the seeds where the "
             "map lowers the error (map's gain > 0); mean and paired-t 95 % CI over those seeds (CI from 3 of "
             "them); 'share of means' is the same ratio of the seed means. 100 % = PnS recovers the whole gain "
             "of the map; 0 % = none of it; below 0 = PnS is worse than LAformer without it.", "",
             "The paper's share (its Table 2: nuScenes, full data, HD map): " + ", ".join(
                 f"{table(NUMBER).columns[m]} {v:.1f} %" for m, v in paper.items() if v is not None)
             + " — the paper's number, not a reference for the small sets below.", "",
             "| dataset | map | PnS form | metric | map's gain per seed (m) | PnS gain per seed (m) | share per seed | "
             "mean share | 95 % CI | share of means | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        if "share_percent" not in e:
            lines.append(f"| {e['dataset']} | {e['map']} | {e['pns_form']} | {e['metric']} | - | - | - | - | - | - | "
                         f"{e['status']} |")
            continue
        gains = ", ".join(f"{g:+.3f}" for g in e["map_gain"])
        pgains = ", ".join(f"{g:+.3f}" for g in e["pns_gain"])
        shares = ", ".join("n/a" if s is None else f"{s:.0f} %" for s in e["share_percent"])
        ci = "-" if e["ci95"] is None else f"[{e['ci95'][0]:.0f}, {e['ci95'][1]:.0f}] %"
        mean = "-" if e["mean_percent"] is None else f"{e['mean_percent']:.0f} % (n={e['n']})"
        of_means = "-" if e["share_of_means_percent"] is None else f"{e['share_of_means_percent']:.0f} %"
        lines.append(f"| {e['dataset']} | {e['map']} | {e['pns_form']} | {e['metric']} | {gains} | {pgains} | "
                     f"{shares} | {mean} | {ci} | {of_means} | {e['status']} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------- the script
def parser() -> argparse.ArgumentParser:
    p = make_parser(NUMBER, __doc__.splitlines()[0], datasets=TABLE2_DATASETS, default_dataset="all")
    add_vehicle_args(p)
    p.add_argument("--datasets", nargs="+", default=None, choices=list(MAP_DATASETS), metavar="KEY",
                   help="several datasets in one results file (replaces --dataset); choices: "
                        + ", ".join(MAP_DATASETS))
    p.add_argument("--map-seeds", type=int, nargs="+", default=None, metavar="SEED",
                   help="seeds of the map rows (LAformer+map ± PnS; default: --seeds): a map run costs about 7 "
                        "map-free ones, so the map rows can rest on fewer seeds; every effect and share pairs "
                        "the seeds its rows share")
    p.add_argument("--map-forms", nargs="+", default=None, choices=["paper", "extended"], metavar="FORM",
                   help="PnS forms of the map rows (default: --pns-forms); the other form's map rows read 'not run'")
    p.add_argument("--skip-map-rows", action="store_true",
                   help="run only the map-free rows (LAformer ± PnS); the map rows read 'not run: --skip-map-rows'")
    p.add_argument("--dataset-epochs", nargs="+", default=None, type=_key_value, metavar="KEY=EPOCHS",
                   help="per-dataset epochs, e.g. av2_sensor=3 argoverse2=25 (over --epochs and the defaults)")
    return p


def _key_value(text: str) -> tuple[str, int]:
    key, sep, value = text.partition("=")
    if not sep or key not in MAP_DATASETS or not value.isdigit() or int(value) < 1:
        raise argparse.ArgumentTypeError(
            f"expected KEY=EPOCHS with KEY one of {', '.join(MAP_DATASETS)} and EPOCHS >= 1, got {text!r}")
    return key, int(value)


def selected_keys(args: argparse.Namespace) -> list[str]:
    """The datasets of one run: ``--datasets`` when given, else ``--dataset`` (``all``: every one)."""
    if getattr(args, "datasets", None):
        return list(dict.fromkeys(args.datasets))
    return list(MAP_DATASETS) if args.dataset == "all" else [args.dataset]


def dataset_args(args: argparse.Namespace, key: str) -> argparse.Namespace:
    """``args`` with ``--epochs`` replaced by ``--dataset-epochs``' value for ``key`` (when it has one)."""
    per = dict(getattr(args, "dataset_epochs", None) or ())
    return argparse.Namespace(**{**vars(args), "epochs": per[key]}) if key in per else args


def _group_lines(plan: MapData, budget, targets: str, eval_split: str, missing: str | None,
                 moving: float | None = None) -> list[str]:
    est_free = estimated_run_seconds(plan.key, budget, False, targets)
    est_map = estimated_run_seconds(plan.key, budget, True, targets)
    est = ("estimated wall time per run on this 2-core CPU (1 thread, from a timed 1-epoch run): map-free "
           f"{'?' if est_free is None else f'{est_free / 60:.0f} min'}, with the {plan.map_label} "
           f"{'?' if est_map is None else f'{est_map / 60:.0f} min'}")
    lines = [f"data: {plan.size(targets, moving)}" + ("" if plan.paper_data else f" — {SMALL_DATA_WARNING}"),
             f"protocol: {plan.protocol}; evaluated on the {eval_split} split",
             f"budget: {budget.describe()}; {est}"]
    if missing:
        lines.append(missing)
    return lines


def map_seeds_for(args: argparse.Namespace):
    """``variant -> seeds``: ``--map-seeds`` for the map rows, ``--seeds`` for the others."""
    seeds, map_seeds = list(args.seeds), getattr(args, "map_seeds", None)
    return lambda v: list(map_seeds) if (map_seeds and v.use_map) else seeds


def map_forms_for(args: argparse.Namespace):
    """``variant -> PnS forms``: ``--map-forms`` (within ``--pns-forms``) for the map rows, ``--pns-forms`` else."""
    forms = tuple(getattr(args, "pns_forms", None) or ("paper", "extended"))
    map_forms = tuple(f for f in (getattr(args, "map_forms", None) or forms) if f in forms)
    return lambda v: map_forms if v.use_map else forms


def run_dataset(args, plan: MapData) -> tuple[list[Row], DataGroup, list[Effect], list[dict[str, Any]], str]:
    """The rows, group, effects and recovered shares of one dataset."""
    version = getattr(args, "nuscenes_version", "v1.0-trainval")
    if plan.key == "nuscenes" and version != "v1.0-trainval":  # the devkit's mini tables: not the paper's data
        plan = replace(plan, title=f"nuScenes {version} (nuscenes-devkit tables)", paper_data=False,
                       folders=(version,))
    budget = dataset_budget(dataset_args(args, plan.key), plan.key)
    root = data_root_or_none(args.data_root)
    targets = getattr(args, "targets", "focal") or "focal"
    moving = getattr(args, "min_target_displacement", None)
    rule = target_rule(plan, targets, moving)
    base_variants = variants(plan)
    expanded = with_forms(base_variants)
    standin = not plan.paper_data
    if plan.key == "nuscenes":
        data, desc, missing = vehicle_data(argparse.Namespace(**{**vars(args), "dataset": "nuscenes"}), budget)
        free = mapped = data
        missing_for = None
    else:
        desc = f"{plan.key}: {plan.title}" + rule
        missing = plan.missing(root)
        free = mapped = None
        if missing is None:
            free, mapped = map_dataset_specs(plan, root, budget, targets, moving)

        def missing_for(v, plan=plan, root=root, missing=missing):
            if v.use_map and getattr(args, "skip_map_rows", False):
                return "not run: --skip-map-rows (map-free rows only in this run)"
            return missing or plan.missing(root, maps=v.use_map)

    print(f"Table 2: {desc}, {budget.describe()}" + (f" ({missing})" if missing else ""), flush=True)
    card = {"budget": budget.describe(), "dataset_size": plan.size(targets, moving),
            "estimated_run_s": {"map-free": estimated_run_seconds(plan.key, budget, False, targets),
                                "map": estimated_run_seconds(plan.key, budget, True, targets)}}
    if not plan.paper_data:
        card["small_data"] = SMALL_DATA_WARNING
    if plan.map_label != "HD":
        card["map_kind"] = "road map: OpenStreetMap road centre lines (map='osm_navmap'), NOT lanes, NOT an HD map"
    rows = run_vehicle_variants(args, NUMBER, expanded, budget, free, desc, missing, standin,
                                data_for=lambda v: mapped if v.use_map else free, missing_for=missing_for,
                                card_extra=card, eval_split=plan.eval_split, seeds_for=map_seeds_for(args),
                                forms_for=map_forms_for(args))
    got = {r.label: r for r in rows}
    p, m = plan.prefix, plan.map_label
    ordered = []
    for plain, with_pns, tag in ((p + "LAformer", p + "LAformer+PnS", "map-free"),
                                 (p + f"LAformer+{m}", p + f"LAformer+{m}+PnS", f"with {m}")):
        paper_row = f"Improvement (PnS, {tag})" if tag in ("map-free", "with HD") else None
        label = f"{p}Improvement (PnS, {tag})"
        ordered += [got[plain], got[with_pns], got[with_pns + EXTENDED_SUFFIX],
                    percent_improvement_row(label, NUMBER, paper_row, got[plain], got[with_pns], METRICS),
                    percent_improvement_row(label + EXTENDED_SUFFIX, NUMBER, paper_row, got[plain],
                                            got[with_pns + EXTENDED_SUFFIX], METRICS)]
    for row in ordered:
        row.standin = standin
    forms = getattr(args, "pns_forms", None) or ("paper", "extended")
    shares = share_entries(plan, got, forms)
    title = (f"{plan.key}: {plan.title}" if not plan.paper_data else plan.title) + rule
    group = DataGroup(plan.key, title, [r.label for r in ordered], plan.paper_data,
                      _group_lines(plan, budget, targets, plan.eval_split, missing, moving),
                      {"size": plan.size(targets, moving), "budget": budget.to_dict(), "eval_split": plan.eval_split,
                       "map": m, "small_data": None if plan.paper_data else SMALL_DATA_WARNING,
                       "targets": targets if plan.key == "argoverse1" else None})
    return ordered, group, form_effects(effects_of(plan), base_variants), shares, f"{plan.key}: {budget.describe()}"


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    args = parse_args(parser(), argv, allow_unknown)
    t0 = time.perf_counter()
    keys = selected_keys(args)
    rows: list[Row] = []
    groups: list[DataGroup] = []
    effects: list[Effect] = []
    shares: list[dict[str, Any]] = []
    budgets = []
    for key in keys:
        r, g, e, s, b = run_dataset(args, MAP_DATASETS[key])
        rows += r
        groups.append(g)
        effects += e
        shares += s
        budgets.append(b)
    info = table(NUMBER)
    k_rule = ("K = 10: all 10 modes; K = 5: the 5 most probable of the same 10-mode model"
              if mode_models(args) == "shared" else "K = 10 from a 10-mode model, K = 5 from a separate 5-mode model")
    setup = base_setup(args, None, number=NUMBER,
                       ours="LAformer without map (trajectories only); with PnS (paper form, and the extended form "
                            "beside it; K = 2, λ = 0.5, L2) in place of the lane-aware module; with the map (lanes + "
                            "lane-aware module: an HD map where the data has one, the OSM road map on Argoverse 1); "
                            "with the map and PnS",
                       dataset="; ".join(g.title for g in groups),
                       protocol=f"per dataset (below). Modes: {k_rule}; best-of-K per agent. Paper: {info.protocol}.")
    setup["budget"] = "; ".join(budgets)
    if getattr(args, "map_seeds", None) and not getattr(args, "skip_map_rows", False):
        setup["seeds"] = (f"{setup['seeds']} (map-free rows); map rows: "
                          f"{', '.join(str(s) for s in args.map_seeds)} (--map-seeds); every effect and share "
                          "pairs the seeds its two rows share")
    notes = ["Improvement rows are percentages, 100 · (without PnS − with PnS) / without PnS (positive = PnS better).",
             "Within one dataset every row trains and evaluates on the same samples in the same order; the map-free "
             "rows' model has no lane module (on Argoverse 1 they use the map-free data, the runs Tables 5-8 share).",
             "Argoverse 1 has no HD map here: its map rows use the OpenStreetMap road graph (map='osm_navmap'), road "
             "centre lines cut into LAformer's lane chunks, labelled 'road map' and never 'HD'. The paper has no "
             "road-map rows: their effects are read against stated hypotheses (a map lowers the error; with a map "
             "PnS changes nothing, the paper's +HD finding), not against a paper number.",
             "The small sets (av2_sensor, nuscenes_scenarionet, argoverse2, argoverse1) are NOT the paper's data: "
             "their rows carry no paper value and no 'measured − paper' difference; each effect's verdict compares "
             "the direction of its CI with the paper's relative change on nuScenes.",
             f"{SMALL_DATA_WARNING[0].upper()}{SMALL_DATA_WARNING[1:]}."]
    report = SeparateDataReport(NUMBER, "LAformer ± PnS ± map: the share of the map's gain PnS recovers", METRICS,
                                rows, setup, notes, effects, groups=groups, paper_rows=PAPER_ROWS,
                                paper_title=f"{info.dataset} test set, full data",
                                extra_json={"map_gain_recovered": shares, "paper_share_percent": paper_share()})
    report.extra_sections.append(("Share of the map's gain recovered by map-free PnS", share_markdown(shares)))
    assert list(info.columns) == METRICS
    return finish(report, args, t0)


if __name__ == "__main__":
    sys.exit(main())
