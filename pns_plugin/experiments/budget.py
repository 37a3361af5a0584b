"""Learning curves: the training budget at which a baseline arm becomes competent (``pns reproduce budget``).

``pns reproduce budget`` runs it on the paper's Table 1 (its ``tables`` module is passed in, so this library layer
imports nothing of the reproductions): the published GATraj on ETH/UCY.

A learning curve per held-out subset: the Table 1 baseline arm (published GATraj, ``--recipe``: validation every
epoch on the last 10 % of every training file's frames) trained at several budgets, each budget a full run whose
cosine schedule spans it (``epochs = multiplier × 20`` at 150 batches an epoch: schedules scale with the run, a
budget is never a prefix of a longer run). Each point is the *validation*-selected epoch's validation error divided
by the best trivial baseline on the same validation targets (:func:`pns_plugin.engine.baselines.evaluate_baselines`
on the ``val`` split, the multi-modal CV fitted on ``train``); the gate is the effects' (≤ 0.9,
:data:`pns_plugin.experiments.stats.COMPETENCE_FACTOR`). Test errors are recorded beside, never used.

Where no budget passes, the projection fits ``ratio = a + b · log2(steps)`` (:func:`scipy.stats.linregress`) to the
per-budget seed means and solves for the gate; it is an extrapolation and says so, with the CPU time it implies at
the runs' measured seconds per step. Every run goes through Table 1's run store, so the 1 × budget reuses Table 1's
committed records and a finished budget never trains again.

Writes ``<out>/budget.json``, ``budget.md`` and ``budget.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError
from pns_plugin.experiments.stats import COMPETENCE_FACTOR, competence

__all__ = ["SUBSETS", "MULTIPLIERS", "METRICS", "OUT", "SEEDS_NEEDED", "FORMS", "plan", "projection", "curve",
           "markdown", "figure", "needed", "readme_line", "coverage", "coverage_line", "main"]

#: The subsets whose Table 1 baseline is not competent at the recipe (zara2 passes; it may be added).
SUBSETS = ("hotel", "zara1", "eth", "univ")
#: Budgets as multiples of the recipe's 20 epochs × 150 batches (1: Table 1's own runs).
MULTIPLIERS = (0.25, 0.5, 1.0, 2.0, 4.0)
METRICS = ("minADE_20", "minFDE_20")
#: The results folder's subfolder it writes (``<results>/budget``).
OUT = "budget"
#: The recipe's epochs (``specs/eth_ucy.toml`` ``[recipes.recipe]``); budgets are multiples of it.
RECIPE_EPOCHS = 20
#: Seeds Table 1 needs per arm at a subset's competence budget before the subset counts as judged there.
SEEDS_NEEDED = {"hotel": 5, "zara1": 5, "eth": 3, "univ": 3}
#: The PnS forms whose Table 1 rows a subset needs at its competence budget.
FORMS = ("paper", "extended")
#: The split name of a Table 1 effect the curves speak for: the curves are of Table 1's default protocol.
SPLIT = "eth_ucy/{subset} (gatraj protocol)"


def _table1_argv(subsets, seeds, epochs: int, smoke: bool) -> list[str]:
    if smoke:
        return ["--smoke", "--world-standin", "--baseline-only", "--subsets", *subsets, "--seeds",
                *map(str, seeds), "--epochs", str(epochs), "--threads", "1", "--allow-dirty"]
    return ["--recipe", "--baseline-only", "--subsets", *subsets, "--seeds", *map(str, seeds), "--epochs",
            str(epochs), "--threads", "1"]


def plan(subsets, multipliers, seeds, smoke: bool = False, store=None, tables=None) -> list[dict[str, Any]]:
    """``[{"subset", "multiplier", "epochs", "seed", "job"}]``: Table 1's baseline-arm jobs at every budget (its own
    planner, so the 1 × jobs are Table 1's; ``smoke``: its tiny world stand-ins with validation every epoch).
    ``tables``: the reproductions' tables module (``parser``, ``experiment``, ``params_of``, ``paper``)."""
    from pns_plugin.experiments.runner import Runner
    from pns_plugin.experiments.store import RunStore

    out = []
    for m in multipliers:
        epochs = max(1, round(m * (1 if smoke else RECIPE_EPOCHS)))
        if not smoke and not math.isclose(epochs, m * RECIPE_EPOCHS):
            raise ConfigError(f"pns reproduce budget: --multipliers {m} gives {m * RECIPE_EPOCHS} epochs; "
                              f"expected a multiple of 1/{RECIPE_EPOCHS}")
        args = tables.parser(1).parse_args(_table1_argv(subsets, seeds, epochs, smoke))
        args.allow_dirty = True
        runner = Runner(tables.experiment(1), tables.params_of(1, args),
                        store or RunStore("unused", code_version="v", clean=True), tables.paper(1))
        runner.args = args
        for item in runner.plan():
            for seed, _, job in item["jobs"]:
                if smoke:
                    job = replace(job, cfg=replace(job.cfg, val_every=1))
                out.append({"subset": job.data.subset if not smoke else item["block"].name, "multiplier": m,
                            "epochs": epochs, "seed": seed, "job": job})
    return out


def _selected(record: dict[str, Any]) -> dict[str, Any]:
    """The validation-selected epoch's entry of a run record's history."""
    history = record["history"]
    best = history[-1].get("val_best_epoch")
    if best is None:
        raise ConfigError(f"pns reproduce budget: run {Path(record['run_dir']).name} has no validation history "
                          "(val_every = 0); expected the recipe's validation every epoch")
    return next(h for h in history if h["epoch"] == best)


def projection(steps: list[float], ratios: list[float], gate: float = COMPETENCE_FACTOR) -> dict[str, Any]:
    """Where ``ratio = a + b · log2(steps)`` (least squares over the points) reaches ``gate``.

    Args:
        steps: optimiser steps of each budget, ``(B,)``, all > 0.
        ratios: the ratio at each budget (seed mean), ``(B,)``.

    Returns:
        ``{"slope_per_doubling": b, "intercept": a, "r": r, "projected_steps": s | None, "reason": ...}``;
        ``projected_steps`` is ``2 ** ((gate - a) / b)`` when the fitted ratio falls with steps, else ``None``.
    """
    from scipy.stats import linregress

    if len(steps) < 3:
        return {"projected_steps": None, "reason": f"{len(steps)} budget(s); a projection needs at least 3"}
    fit = linregress([math.log2(s) for s in steps], ratios)
    out = {"slope_per_doubling": float(fit.slope), "intercept": float(fit.intercept), "r": float(fit.rvalue),
           "fitted_on_steps": list(steps)}
    if fit.slope >= 0:
        out.update(projected_steps=None, reason="the ratio does not fall with more steps on these budgets")
    else:
        out.update(projected_steps=float(2 ** ((gate - fit.intercept) / fit.slope)),
                   reason="extrapolated: linear in log2(steps) beyond the measured budgets")
    return out


def curve(points: list[dict[str, Any]], baselines: dict[str, Any], recipe_steps: int,
          test_baselines: dict[str, Any] | None = None) -> dict[str, Any]:
    """One subset's learning curve: ``points`` (``{"multiplier", "steps", "seed", "val", "wall_s", ...}``) grouped
    by budget, the ratio to ``baselines["best"]`` per metric, the first budget whose seed mean passes the gate and,
    per metric, the projection (:func:`projection`) in steps, recipe multiples and CPU hours (one thread).
    ``test_baselines`` (the effects' own, ``baselines.json``): each budget's test error over the best trivial
    baseline on the test targets too, the ratio Table 1's competence gate reads (reported, never selected on)."""
    budgets: dict[float, list[dict[str, Any]]] = {}
    for p in points:
        budgets.setdefault(p["multiplier"], []).append(p)
    rows = []
    for m in sorted(budgets):
        ps = budgets[m]
        row = {"multiplier": m, "steps": ps[0]["steps"], "seeds": [p["seed"] for p in ps],
               "wall_s": statistics.fmean(p["wall_s"] for p in ps)}
        for metric in METRICS:
            best = baselines["best"][metric]["value"]
            vals = [p["val"][metric] for p in ps]
            row[metric] = {"val": statistics.fmean(vals), "ratio": statistics.fmean(v / best for v in vals),
                           "ratios": [v / best for v in vals], "test": statistics.fmean(p["test"][metric] for p in ps)}
            if test_baselines is not None:
                row[metric]["test_ratio"] = row[metric]["test"] / test_baselines["best"][metric]["value"]
        rows.append(row)
    s_per_step = statistics.fmean(r["wall_s"] / r["steps"] for r in rows)
    gate = {}
    for metric in METRICS:
        passed = next((r["steps"] for r in rows if r[metric]["ratio"] <= COMPETENCE_FACTOR), None)
        proj = projection([r["steps"] for r in rows], [r[metric]["ratio"] for r in rows])
        s = proj.get("projected_steps")
        if s is not None:
            proj.update(multiplier=s / recipe_steps, cpu_hours_one_thread=s * s_per_step / 3600)
        gate[metric] = {"passed_at_steps": passed, "projection": proj}
    out_test = {} if test_baselines is None else {"test_baselines": {k: test_baselines["best"][k] for k in METRICS}}
    return {"baselines": {k: baselines["best"][k] for k in METRICS}, **out_test,
            "num_val_targets": baselines.get("protocol_card", {}).get("num_agents"),
            "seconds_per_step": s_per_step, "budgets": rows, "gate": gate}


def recipe_steps_of(c: dict[str, Any]) -> int:
    """The recipe's (1 ×) optimiser steps, read off one subset's curve: its first budget's steps over its multiplier."""
    first = c["budgets"][0]
    return round(first["steps"] / first["multiplier"])


def needed(c: dict[str, Any], recipe_steps: int) -> dict[str, Any]:
    """What one subset's curve says of both metrics together (every Table 1 effect of the subset needs its own
    metric's gate): ``{"status": "met" | "projected" | "not projected", "steps", "multiplier"[, "cpu_hours"]}``;
    ``steps``: the budget where both pass, or the larger of the projections of those that do not."""
    gates = [c["gate"][m] for m in METRICS]
    if all(g["passed_at_steps"] is not None for g in gates):
        steps = max(g["passed_at_steps"] for g in gates)
        return {"status": "met", "steps": steps, "multiplier": steps / recipe_steps}
    open_ = [g["projection"] for g in gates if g["passed_at_steps"] is None]
    if any(p.get("projected_steps") is None for p in open_):
        return {"status": "not projected", "steps": None, "multiplier": None}
    worst = max(open_, key=lambda p: p["projected_steps"])
    return {"status": "projected", "steps": worst["projected_steps"], "multiplier": worst["multiplier"],
            "cpu_hours": worst["cpu_hours_one_thread"]}


def readme_line(payload: dict[str, Any]) -> str:
    """The README first screen's sentence on the competence budget, generated from ``budget.json`` (a test checks
    that the README holds exactly this text, whitespace aside)."""
    parts, val_met, test_met, top_m = [], [], [], None
    for subset, c in payload["subsets"].items():
        top = c["budgets"][-1]
        top_m = top["multiplier"]
        n = needed(c, recipe_steps_of(c))
        if n["status"] == "met":
            val_met.append(f"{subset} at {n['multiplier']:g} ×")
        test = [top[m].get("test_ratio") for m in METRICS]
        if all(t is not None and t <= COMPETENCE_FACTOR for t in test):
            test_met.append(subset)
        parts.append(f"{subset} " + " / ".join(f"{top[m]['ratio']:.2f}" for m in METRICS)
                     + (", test " + " / ".join(f"{t:.2f}" for t in test) if None not in test else ""))
    budgets = [b["multiplier"] for b in next(iter(payload["subsets"].values()))["budgets"]]
    seeds = sorted({s for c in payload["subsets"].values() for b in c["budgets"] for s in b["seeds"]})
    return (f"Learning curves ({len(budgets)} budgets, {min(budgets):g}–{max(budgets):g} × the recipe, {len(seeds)} "
            f"seed{'s' if len(seeds) > 1 else ''}, `{payload['provenance']['commit'][:7]}`, "
            f"[budget.md](reproductions/results/budget/budget.md)), validation minADE_20 / minFDE_20 over the best "
            f"trivial baseline at {top_m:g} ×: " + "; ".join(parts) + ". The validation gate is met by "
            + (", ".join(val_met) or "none") + "; the test gate at " + f"{top_m:g} × by "
            + (", ".join(test_met) or "none") + ".")


def _file_steps(data: dict[str, Any]) -> int | None:
    """Optimiser steps of a results file's budget (``setup.budget_fields``): ``epochs × max_steps_per_epoch`` at the
    recipe's batch 16 and no sequence limit, else ``None`` (not a budget the curves measure)."""
    b = (data.get("setup") or {}).get("budget_fields") or {}
    if b.get("batch_size") != 16 or b.get("limit") or not b.get("epochs") or not b.get("max_steps_per_epoch"):
        return None
    return int(b["epochs"]) * int(b["max_steps_per_epoch"])


def coverage(payload: dict[str, Any], judged_pairs: list[tuple[dict[str, Any], dict[str, Any]]],
             arms: list[tuple[dict[str, Any], dict[str, Any]]] = ()) -> dict[str, Any]:
    """``effects.json``'s ``competence_budget``: for every subset of the learning curves, the budget where the
    validation gate passes (:func:`needed`), how its published GATraj fares on test there, and which of Table 1's
    effects were measured at that budget.

    Competence is judged before PnS: where no PnS form has effects at the budget yet and the published GATraj
    there, over the seeds needed, is above the gate (ratio > :data:`~pns_plugin.experiments.stats.COMPETENCE_FACTOR`)
    on every metric, every PnS effect there would read ``not competent``, so the subset reads ``not competent`` and
    its PnS rows are not needed.

    Args:
        payload: ``budget.json``.
        judged_pairs: ``[(judged effect, its results file's data)]``, every effect of ``effects.json``; those of
            Table 1 whose ``split`` names the subset and whose file's budget (:func:`_file_steps`) is the gate's
            count.
        arms: ``[(baseline arm, its results file's data)]``
            (:func:`~pns_plugin.experiments.report.baseline_arms` of every current results file, ``--baseline-only``
            ones included); per subset and metric, the one at the budget with the most seeds.

    Returns:
        ``{"rule", "entries": [{"subset", "gate", "budget_steps", "multiplier", "test_ratio_at_budget",
        "seeds_needed", "baseline_arm": {metric: {"ratio", "seeds", "row"}}, "forms": {form: {"seeds",
        "verdicts"}}, "status", "missing"}]}``; ``status``: ``judged`` (every form of :data:`FORMS` at
        :data:`SEEDS_NEEDED` seeds or more), ``partly judged``, ``not competent`` (no form yet, and the baseline arm
        at the seeds needed fails the test gate on every metric), ``not run`` (no effect at that budget) or ``not
        reached`` (no measured budget passes; ``projection`` instead). A Table 1 subset without a curve (zara2:
        competent at the recipe) is read at the recipe (``gate``: ``"recipe"``), where its effects' own competence
        gate judges it.
    """
    entries = []
    recipe_steps = recipe_steps_of(next(iter(payload["subsets"].values())))
    head, tail = SPLIT.split("{subset}")
    table1 = sorted({e["split"][len(head):-len(tail)] for e, _ in judged_pairs if e.get("table") == 1
                     and str(e.get("split", "")).startswith(head) and str(e["split"]).endswith(tail)})
    for subset in list(payload["subsets"]) + [s for s in table1 if s not in payload["subsets"]]:
        c = payload["subsets"].get(subset)
        # a subset without a curve is judged at the recipe, where its own effects' competence gate reads it
        n = needed(c, recipe_steps) if c else {"status": "recipe", "steps": recipe_steps, "multiplier": 1.0}
        entry: dict[str, Any] = {"subset": subset, "gate": n["status"], "budget_steps": n["steps"],
                                 "multiplier": n["multiplier"], "seeds_needed": SEEDS_NEEDED.get(subset, 3)}
        if n["status"] not in ("met", "recipe"):
            entry.update(status="not reached", projection={k: v for k, v in n.items() if k != "status"},
                         curve={m: [[b["steps"], b[m]["ratio"]] for b in c["budgets"]] for m in METRICS},
                         missing=[f"no measured budget passes the validation gate ({n['status']})"])
            entries.append(entry)
            continue
        if c:
            at = next(b for b in c["budgets"] if b["steps"] == n["steps"])
            entry["test_ratio_at_budget"] = {m: at[m].get("test_ratio") for m in METRICS}
        forms: dict[str, dict[str, Any]] = {}
        for e, data in judged_pairs:
            if (e.get("table") != 1 or e.get("split") != SPLIT.format(subset=subset)
                    or e.get("pns_form") not in FORMS or _file_steps(data) != n["steps"]):
                continue
            f = forms.setdefault(e["pns_form"], {"seeds": None, "verdicts": {}})
            f["seeds"] = len(e["seeds"]) if f["seeds"] is None else min(f["seeds"], len(e["seeds"]))
            f["verdicts"][e["metric"]] = e["verdict"]
        base: dict[str, dict[str, Any]] = {}  # metric -> the arm at the budget with the most seeds
        for a, data in arms:
            m = a["metric"].rsplit(":", 1)[-1]  # Table 1 names its metrics "hotel:minADE_20"
            if (a["split"] == SPLIT.format(subset=subset) and _file_steps(data) == n["steps"]
                    and a["seeds"] > base.get(m, {}).get("seeds", 0)):
                base[m] = a
        if base:
            entry["baseline_arm"] = {m: {k: base[m][k] for k in ("ratio", "seeds", "row")} for m in METRICS
                                     if m in base}
        missing = [f"{form}: not run" if form not in forms else
                   f"{form}: {forms[form]['seeds']} of {entry['seeds_needed']} seeds"
                   for form in FORMS if form not in forms or forms[form]["seeds"] < entry["seeds_needed"]]
        failed = all(m in base and base[m]["seeds"] >= entry["seeds_needed"]
                     and not competence(base[m]["mean"], base[m]["trivial"]) for m in METRICS)  # the effects' gate
        status = ("judged" if not missing else "partly judged" if forms else "not competent" if failed
                  else "not run")
        entry.update(forms=dict(sorted(forms.items())), status=status, missing=missing)
        entries.append(entry)
    return {"rule": "Table 1 counts as judged on a subset at the budget where its published GATraj passes the "
                    "validation gate (budget.json's learning curves), once every PnS form has its effects there at "
                    "the seeds needed (" + ", ".join(f"{k} {v}" for k, v in SEEDS_NEEDED.items()) + "); the effects' "
                    "own competence gate (the test ratio) still decides each verdict. Competence is judged before "
                    "PnS: where no form has effects there yet and the published GATraj, over the seeds needed, is "
                    f"above {COMPETENCE_FACTOR} x the best trivial baseline on test on every metric, every PnS effect "
                    "there would read 'not competent', so the subset reads 'not competent' and its PnS rows are not "
                    "needed",
            "curves_commit": payload["provenance"]["commit"], "entries": entries}


def coverage_line(section: dict[str, Any]) -> str:
    """The README first screen's sentence on where Table 1 stands at the competence budget (a test checks that the
    README holds exactly this text, whitespace aside)."""
    parts = []
    for e in section["entries"]:
        if e["status"] == "not reached":
            m = e["projection"].get("multiplier")
            parts.append(f"{e['subset']} not reached" + (f" (projected at {m:.1f} ×)" if m else " (no projection)"))
            continue
        verdicts = [v for f in e.get("forms", {}).values() for v in f["verdicts"].values()]
        counts = ", ".join(f"{verdicts.count(v)} {v}" for v in sorted(set(verdicts)))
        state = {"judged": f"judged ({counts})", "not run": "not run",
                 "not competent": f"not competent ({_arm_text(e)}; PnS rows not run)"}.get(
            e["status"], f"{e['status']} ({counts}; {', '.join(e['missing'])})")
        parts.append(f"{e['subset']} ({e['multiplier']:g} ×) {state}")
    return ("Table 1 at the competence budget (`effects.json`'s `competence_budget`): "
            + "; ".join(parts) + ".")


def _arm_text(entry: dict[str, Any]) -> str:
    """``published GATraj 1.02 / 0.99 × the best trivial baseline on test, 5 seeds``: a coverage entry's baseline
    arm at its budget (``baseline_arm``), metrics in :data:`METRICS` order."""
    arm = entry.get("baseline_arm") or {}
    if not arm:
        return "no baseline arm"
    seeds = sorted({a["seeds"] for a in arm.values()})
    ratios = " / ".join(f"{arm[m]['ratio']:.2f}" for m in METRICS if m in arm)
    return f"published GATraj {ratios} × the best trivial baseline on test, {'-'.join(map(str, seeds))} seeds"


def _test_cell(cell: dict[str, Any]) -> str:
    return f"{cell['test']:.3f}" + (f" ({cell['test_ratio']:.2f})" if "test_ratio" in cell else "")


def _fmt_steps(s: float | None) -> str:
    return "–" if s is None else f"{s:,.0f}"


def markdown(payload: dict[str, Any]) -> str:
    """``budget.md``: per subset, the ratio at every budget and the gate's verdict or projection."""
    lines = ["# The budget at which the published GATraj is competent on ETH/UCY (validation learning curves)", "",
             f"From `{payload['command']}` at commit `{payload['provenance']['commit'][:7]}` "
             f"(tree clean: {payload['provenance']['tree_clean']}).", "", payload["rules"]["gate"], "",
             payload["rules"]["projection"], ""]
    for subset, c in payload["subsets"].items():
        base = ", ".join(f"{m} {c['baselines'][m]['value']:.3f} ({c['baselines'][m]['name']})" for m in METRICS)
        lines += [f"## {subset}", "", f"Best trivial baseline on validation: {base}.", "",
                  "| budget | steps | seeds | val minADE_20 (ratio) | val minFDE_20 (ratio) | test minADE_20 (ratio) "
                  "| test minFDE_20 (ratio) | s a run |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in c["budgets"]:
            lines.append(f"| {r['multiplier']:g} × | {r['steps']:,} | {len(r['seeds'])} | "
                         f"{r['minADE_20']['val']:.3f} ({r['minADE_20']['ratio']:.2f}) | "
                         f"{r['minFDE_20']['val']:.3f} ({r['minFDE_20']['ratio']:.2f}) | "
                         f"{_test_cell(r['minADE_20'])} | {_test_cell(r['minFDE_20'])} | {r['wall_s']:.0f} |")
        lines.append("")
        for metric in METRICS:
            g = c["gate"][metric]
            p = g["projection"]
            if g["passed_at_steps"] is not None:
                text = f"passes the gate at {g['passed_at_steps']:,} steps"
            elif p.get("projected_steps") is not None:
                text = (f"not reached; projected at {_fmt_steps(p['projected_steps'])} steps ({p['multiplier']:.1f} × "
                        f"the recipe, ~{p['cpu_hours_one_thread']:.1f} CPU hours at one thread; slope "
                        f"{p['slope_per_doubling']:+.3f} a doubling, r = {p['r']:.2f}; {p['reason']})")
            else:
                text = f"not reached; no projection ({p['reason']})"
            lines.append(f"- {metric}: {text}.")
        lines.append("")
    return "\n".join(lines)


def figure(payload: dict[str, Any], path: Path) -> Path:
    """``budget.png``: ratio to the best trivial baseline against steps (log scale), one line per subset (validation
    solid, test dotted), one panel per metric, the gate dotted black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(5.5 * len(METRICS), 4), squeeze=False)
    for ax, metric in zip(axes[0], METRICS):
        for subset, c in payload["subsets"].items():
            xs = [r["steps"] for r in c["budgets"]]
            line, = ax.plot(xs, [r[metric]["ratio"] for r in c["budgets"]], "o-", label=f"{subset} (validation)")
            if all("test_ratio" in r[metric] for r in c["budgets"]):
                ax.plot(xs, [r[metric]["test_ratio"] for r in c["budgets"]], "x:", color=line.get_color(),
                        label=f"{subset} (test, not selected on)")
            for r in c["budgets"]:
                ax.plot([r["steps"]] * len(r[metric]["ratios"]), r[metric]["ratios"], ".", color=line.get_color(),
                        alpha=0.4)
            p = c["gate"][metric]["projection"]
            if p.get("projected_steps"):
                x2 = max(xs[-1], min(p["projected_steps"], xs[-1] * 64))
                ax.plot([xs[-1], x2], [p["intercept"] + p["slope_per_doubling"] * math.log2(x)
                                       for x in (xs[-1], x2)], "--", color=line.get_color(), alpha=0.6)
        ax.axhline(COMPETENCE_FACTOR, color="k", lw=0.8, ls=":", label=f"gate ({COMPETENCE_FACTOR})")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("optimiser steps (batch 16)")
        ax.set_ylabel(f"{metric} / best trivial on the same targets")
        ax.set_title(metric)
        ax.legend(fontsize=7, ncol=2)
    fig.suptitle("Published GATraj on ETH/UCY: ratio to the best trivial baseline against budget (validation: "
                 "solid; the held-out scene's test: dotted)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pns reproduce budget", description=__doc__.split("\n\n")[0])
    p.add_argument("--subsets", nargs="+", default=list(SUBSETS), choices=["eth", "hotel", "univ", "zara1", "zara2"])
    p.add_argument("--multipliers", nargs="+", type=float, default=list(MULTIPLIERS),
                   help="budgets as multiples of the recipe's 20 epochs × 150 batches (default %(default)s)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--jobs", type=int, default=None,
                   help="training processes of one thread (default: one per usable core on a CPU, 0 with --smoke)")
    p.add_argument("--out", default=None, help="results folder (default reproductions/results/budget)")
    p.add_argument("--run-store", default=None, help="run records (default reproductions/results/runs)")
    p.add_argument("--work-dir", default=None, help="run folders (default runs/reproductions/runs)")
    p.add_argument("--reuse-only", action="store_true", help="train nothing: a missing run is named and left out")
    p.add_argument("--smoke", action="store_true", help="tiny world stand-ins (never evidence)")
    p.add_argument("--allow-dirty", action="store_true", help="write from a dirty tree (stamped)")
    p.add_argument("--data-root", default=None)
    return p


def main(argv: list[str] | None, tables) -> int:
    """``pns reproduce budget [flags]`` on ``tables`` (the reproductions' tables module)."""
    import os

    from pns_plugin.engine.baselines import evaluate_baselines
    from pns_plugin.experiments.provenance import stamp
    from pns_plugin.experiments.store import auto_workers

    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    if args.data_root:
        os.environ["PNS_DATA_ROOT"] = args.data_root
    if min(args.multipliers) <= 0 or len(set(args.multipliers)) != len(args.multipliers):
        raise ConfigError(f"pns reproduce budget: --multipliers must be distinct and > 0, got {args.multipliers}")
    state = tables.check_tree(args)
    DEFAULT_RESULTS = tables.DEFAULT_RESULTS
    import torch

    torch.set_num_threads(1)
    out = Path(args.out) if args.out else DEFAULT_RESULTS / OUT
    store_args = argparse.Namespace(work_dir=args.work_dir, run_store=args.run_store, smoke=args.smoke, reuse=True)
    store = tables.run_store(store_args, DEFAULT_RESULTS if args.run_store is None else out)
    items = plan(args.subsets, sorted(args.multipliers), args.seeds, args.smoke, store, tables)
    jobs = auto_workers("cpu", smoke=args.smoke) if args.jobs is None else args.jobs
    t0 = time.perf_counter()
    # Longest first: the pool's last job is a short one.
    order = sorted(range(len(items)), key=lambda i: -items[i]["multiplier"])
    print(f"pns reproduce budget: {len(items)} runs ({len(args.subsets)} subsets × {len(args.multipliers)} budgets × "
          f"{len(args.seeds)} seeds), {jobs or 1} process(es) of one thread", flush=True)
    got = store.run_all([items[i]["job"] for i in order], jobs, 1, progress=True, reuse_only=args.reuse_only)
    records = [None] * len(items)
    for i, rec in zip(order, got):
        records[i] = rec
    missing = [f"{it['subset']} {it['multiplier']:g}× seed {it['seed']}" for it, r in zip(items, records) if r is None]
    from pns_plugin.experiments.evaluation_ids import evaluation_id

    book_path = DEFAULT_RESULTS / "baselines.json"
    book = json.loads(book_path.read_text()).get("evaluations", {}) if book_path.is_file() else {}
    subsets: dict[str, Any] = {}
    for subset in args.subsets:
        mine = [(it, r) for it, r in zip(items, records) if it["subset"] == subset and r is not None]
        if not mine:
            continue
        job = mine[0][0]["job"]
        print(f"  {subset}: trivial baselines on the validation split ...", flush=True)
        baselines = evaluate_baselines(job.data, split="val", ks=job.ks, rule=job.rule)
        test_baselines = book.get(evaluation_id(job.data, job.split, job.rule))
        if test_baselines is None and not args.smoke:
            print(f"  {subset}: trivial baselines on the {job.split} split (not in baselines.json) ...", flush=True)
            test_baselines = evaluate_baselines(job.data, split=job.split, ks=job.ks, rule=job.rule)
        points = []
        for it, r in mine:
            sel = _selected(r)
            points.append({"multiplier": it["multiplier"], "epochs": it["epochs"], "seed": it["seed"],
                           "steps": r["history"][-1]["step"], "selected_epoch": sel["epoch"],
                           "val": {m: sel[f"val_{m}"] for m in METRICS}, "test": {m: r["eval"][m] for m in METRICS},
                           "wall_s": r["wall_s"], "run": Path(r["run_dir"]).name})
        recipe_steps = (1 if args.smoke else RECIPE_EPOCHS) * (job.cfg.max_steps_per_epoch or 1)
        subsets[subset] = curve(points, baselines, recipe_steps, test_baselines)
        subsets[subset]["points"] = points
    payload = {
        "command": "pns reproduce budget " + " ".join(tables.portable_argv(argv)),
        "provenance": stamp(state, args.allow_dirty, args.smoke),
        "rules": {
            "gate": (f"Each budget is one run per seed of the published GATraj (Table 1's baseline arm, recipe "
                     f"batch 16, 150 batches an epoch, cosine over the run, validation every epoch on the last 10 % of "
                     f"each training file's frames); its point is the validation-selected epoch's validation error "
                     f"over the best trivial baseline's on the same validation targets. The gate is "
                     f"ratio ≤ {COMPETENCE_FACTOR} (the effects' competence rule), read on the seed mean. Beside it, "
                     f"never used to choose: the same runs' test error over the best trivial baseline on the test "
                     f"targets (baselines.json), the ratio Table 1's effects are gated on."),
            "projection": ("Where no budget passes: ratio = a + b·log2(steps) fitted by least squares "
                           "(scipy.stats.linregress) to the budgets' seed means, solved for the gate. An "
                           "extrapolation beyond the measured budgets, not a measurement; its CPU hours use the runs' "
                           "mean seconds per step at one thread (validation included)."),
        },
        "smoke": args.smoke, "threads": 1, "processes": jobs, "wall_s": time.perf_counter() - t0,
        "missing_runs": missing,
        "subsets": subsets,
    }
    from pns_plugin.utils.atomic import atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "budget.json", json.dumps(payload, indent=1) + "\n")
    atomic_write_text(out / "budget.md", markdown(payload) + "\n")
    figure(payload, out / "budget.png")
    print(markdown(payload))
    if missing:
        print(f"pns reproduce budget: {len(missing)} run(s) not finished: {', '.join(missing)}", file=sys.stderr)
    print(f"budget: {out / 'budget.json'}")
    return 0
