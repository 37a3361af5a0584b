"""The effects figure: ``effects.png``, every effect of an ``effects.json`` as one row with its 95 % CI.

``effects.png`` draws the current effects (``effects.json["effects"]``): the evidence, readable at a glance. The
stale effects (``effects.json["stale"]``: results of earlier code, kept but never read as evidence) go to their
own figure, ``effects_stale.png`` (``--stale``), greyed; ``effects.png`` names their count and that file in its
heading. One panel per (table, evaluated split), panels stacked top to bottom in the order of ``effects.json``;
below them, where ``effects.json`` has them, the effects split by where predecessors exist (``strata``) and what
is left of each effect with X^K replaced by its mean (``xk_share``), as rows of the same kind
(:func:`split_groups`).
A row is one effect: the 95 % CI of the per-seed relative change as a bar, the mean as a dot, the paper's change
as a black diamond where the paper has one, the ±``equivalence_margin`` band (shaded) where the paper reports no
change, the verdict as colour (``not competent`` greyed, its CI verdict kept in the text), and on the right the
mean and CI in numbers, the seeds the CI rests on (``ci_seeds``) and ``seeds_needed``. Each panel has its own x
range, so a ±130 % row does not flatten a ±3 % one. Written with matplotlib's Agg canvas (no pyplot state, no
display), atomically, without a timestamp in the PNG: the same ``effects.json`` gives the same bytes on the same
matplotlib.

``pns reproduce figure`` and ``pns experiment`` draw it with :func:`write_effects_figure`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["VERDICT_COLOURS", "STALE_PNG", "XK_VERDICT", "effect_groups", "split_groups", "figure_path", "row_label",
           "write_effects_figure"]

#: Verdict -> colour of its CI bar and dot (``not competent`` is grey: no conclusion is drawn from it).
VERDICT_COLOURS = {
    "confirmed": "#1a9641",
    "contradicted": "#d7191c",
    "inconclusive": "#e08a00",
    "not competent": "#a0a0a0",
    "check only": "#7a9cc6",
}
#: Colour of every effect under ``stale`` (results made by earlier code: drawn, never read as evidence).
STALE_COLOUR = "#cfcfcf"
#: File name of the stale effects' figure (beside ``effects.json``).
STALE_PNG = "effects_stale.png"
#: The verdict slot and colour of a row of what is left of an effect with X^K replaced by its mean.
XK_VERDICT, XK_COLOUR = "left without X^K", "#6a51a3"
_MUTED = ("not competent", "check only")
_BAND = "#9ecae1"
_BAND_HALF = 0.4  # half the height of a row's equivalence band (rows are 1 apart)


def _table_number(effect: dict[str, Any]) -> int:
    """The effect's ``table`` as an int; one without a number (the demo ablation) sorts after every table."""
    try:
        return int(effect.get("table"))
    except (TypeError, ValueError):
        return 10**6


def _group_title(effect: dict[str, Any]) -> str:
    table = effect["table"]
    head = "Demo ablation (predecessor world)" if table == "demo" else f"Table {table}"
    stale = f"STALE (earlier code, {effect['_stale'][:7]}) · " if effect.get("_stale") else ""
    return f"{stale}{head} · {effect['split']}"


def row_label(effect: dict[str, Any]) -> str:
    """The row's text: comparison · metric · PnS form (the split is in the panel title)."""
    comparison = str(effect["comparison"])
    prefix = str(effect["split"]).split(":", 1)[0] + ": "
    if ":" in str(effect["split"]) and comparison.startswith(prefix):
        comparison = comparison[len(prefix):]  # "av2_sensor: LAformer+PnS vs LAformer" under an av2_sensor panel
    metric = str(effect["metric"]).split(":")[-1]  # "hotel:minADE_20" under a hotel panel
    form = effect.get("pns_form") or "no PnS form"
    return f"{comparison} · {metric} · {form}"


def effect_groups(effects: dict[str, Any], stale: bool = False) -> list[tuple[str, list[dict[str, Any]]]]:
    """``[(panel title, [effect, ...]), ...]`` by table number, and within one table in the order the groups
    first appear in ``effects.json`` (so Table 1's subsets stand together even when one of them comes from a
    later file): its current effects, or with ``stale`` its stale ones (each marked ``_stale`` with its
    commit, drawn greyed)."""
    if stale:
        rows = [{**e, "_stale": group["commit"]} for group in effects.get("stale", []) for e in group["effects"]]
    else:
        rows = effects.get("effects", [])
    groups: dict[str, list[dict[str, Any]]] = {}
    for effect in rows:
        groups.setdefault(_group_title(effect), []).append(effect)
    # a panel's title names its table, so its first effect's table is every one's; sorted() keeps first appearance
    return sorted(groups.items(), key=lambda item: _table_number(item[1][0]))


def split_groups(effects: dict[str, Any]) -> list[tuple[str, list[dict[str, Any]]]]:
    """The panels under the effects: each split PnS effect of ``effects["strata"]`` as its two stratum rows
    (targets with and without a predecessor; their own CI verdicts), and each PnS effect of
    ``effects["xk_share"]`` as the effect left when X^K is replaced by its mean (coloured :data:`XK_COLOUR`, the
    share in its text). Panels by table, then in the order of the sections."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for s in (effects.get("strata") or {}).get("entries", []):
        for row in s["strata"].values():
            groups.setdefault(f"Where predecessors exist · Table {s['table']} · {s['split']}", []).append(row)
    for x in (effects.get("xk_share") or {}).get("entries", []):
        row = {"table": x["table"], "comparison": f"{x['comparison']} [X^K replaced by its mean]",
               "split": x["split"], "metric": x["metric"], "pns_form": x["pns_form"], "seeds": x["seeds"],
               "ci_seeds": len(x["seeds"]), "relative_change_mean": x["residual"]["mean"],
               "ci95": x["residual"]["ci95"], "verdict": XK_VERDICT, "_share": x["share"]}
        groups.setdefault(f"What X^K carries · Table {x['table']} · {x['split']}", []).append(row)
    return sorted(groups.items(), key=lambda item: (not item[0].startswith("Where"), _table_number(item[1][0])))


def figure_path(effects_path: str | Path, stale: bool = False) -> Path:
    """Where the figure of ``effects_path`` goes by default: ``effects.png`` beside it, with ``stale``
    ``effects_stale.png``."""
    return Path(effects_path).with_name(STALE_PNG if stale else "effects.png")


def _numbers(effect: dict[str, Any]) -> str:
    m = effect["relative_change_mean"]
    lo, hi = effect["ci95"]
    needed = effect.get("seeds_needed")
    power = f"n = {effect.get('ci_seeds', len(effect.get('seeds', [])))}, needs {needed if needed else '-'}"
    verdict = effect["verdict"] + (f" (CI: {effect['ci_verdict']})"
                                   if effect["verdict"] in _MUTED and effect.get("ci_verdict") else "")
    if effect.get("_stale"):
        verdict = "stale: " + verdict
    if effect["verdict"] == XK_VERDICT:
        share = effect.get("_share")
        verdict += " · share " + ("- (effect CI covers 0)" if share is None else f"{share:.2f}")
    return f"{m:+.1f} % [{lo:+.1f}, {hi:+.1f}] · {power} · {verdict}"


def _xlim(rows: list[dict[str, Any]]) -> tuple[float, float]:
    values = [0.0]
    for e in rows:
        values += list(e["ci95"]) + [e["relative_change_mean"]]
        if e.get("paper_relative_change") is not None:
            values.append(e["paper_relative_change"])
        if e.get("equivalence_margin") is not None:
            values += [-e["equivalence_margin"], e["equivalence_margin"]]
    lo, hi = min(values), max(values)
    pad = max(1.0, 0.06 * (hi - lo))
    return math.floor(lo - pad), math.ceil(hi + pad)


def _draw_panel(ax, title: str, rows: list[dict[str, Any]]) -> list[str]:
    from matplotlib.ticker import StrMethodFormatter

    labels = []
    n = len(rows)
    for i, effect in enumerate(rows):
        y = n - 1 - i
        colour = STALE_COLOUR if effect.get("_stale") else {**VERDICT_COLOURS, XK_VERDICT: XK_COLOUR}.get(
            effect["verdict"], "#000000")
        margin = effect.get("equivalence_margin")
        if margin is not None:
            ax.fill_betweenx([y - _BAND_HALF, y + _BAND_HALF], -margin, margin, color=_BAND, alpha=0.55, lw=0, zorder=1)
        lo, hi = effect["ci95"]
        ax.plot([lo, hi], [y, y], color=colour, lw=2.6, solid_capstyle="butt", zorder=3)
        ax.plot([lo, lo], [y - 0.25, y + 0.25], color=colour, lw=1.0, zorder=3)
        ax.plot([hi, hi], [y - 0.25, y + 0.25], color=colour, lw=1.0, zorder=3)
        ax.plot([effect["relative_change_mean"]], [y], "o", mfc="white", mec=colour, ms=4.2, mew=1.2, zorder=4)
        if effect.get("paper_relative_change") is not None:
            ax.plot([effect["paper_relative_change"]], [y], "D", color="black", ms=3.8, zorder=5)
        labels.append(row_label(effect))
        ax.text(1.01, y, _numbers(effect), transform=ax.get_yaxis_transform(), va="center", ha="left",
                fontsize=6.6, color=_text_colour(effect))
    ax.axvline(0.0, color="black", lw=0.7, zorder=2)
    ax.set_yticks(range(n))
    ax.set_yticklabels(list(reversed(labels)), fontsize=7)
    for tick, effect in zip(ax.get_yticklabels(), reversed(rows)):
        tick.set_color(_text_colour(effect))
    ax.set_ylim(-0.6, n - 0.4)
    ax.set_xlim(*_xlim(rows))
    ax.xaxis.set_major_formatter(StrMethodFormatter("{x:+.0f} %"))
    ax.tick_params(axis="x", labelsize=6.5, length=2, pad=1)
    ax.tick_params(axis="y", length=0, pad=3)
    ax.grid(axis="x", color="#e6e6e6", lw=0.6, zorder=0)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.set_title(title, fontsize=8, loc="left", fontweight="bold", pad=3)
    return [f"{title} | {label}" for label in labels]


def _text_colour(effect: dict[str, Any]) -> str:
    if effect.get("_stale"):
        return "#9a9a9a"
    return "#707070" if effect["verdict"] in _MUTED else "black"


def write_effects_figure(effects_path: str | Path, png: str | Path | None = None, stale: bool = False) -> list[str]:
    """Draw the current effects of ``effects.json`` at ``effects_path`` to ``png`` (default ``effects.png``
    beside it), or with ``stale`` its stale effects (default ``effects_stale.png``), atomically.

    Returns the rows drawn, top to bottom, as ``"<panel title> | <row label>"`` (one per effect, in the
    order of :func:`effect_groups`, then, for the current effects, one per row of :func:`split_groups`).

    Raises:
        InputError: ``effects_path`` is missing, not JSON, or holds an effect without its mean and CI.
    """
    from pns_plugin.core.errors import InputError
    from pns_plugin.utils.atomic import atomic_open

    effects_path = Path(effects_path)
    try:
        effects = json.loads(effects_path.read_text())
    except FileNotFoundError:
        raise InputError(f"{effects_path}: no such effects file (run `pns reproduce effects` first)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{effects_path}: not JSON ({exc})") from None
    for i, e in enumerate(effects.get("effects", [])):
        missing = [k for k in ("table", "comparison", "split", "metric", "verdict", "relative_change_mean", "ci95")
                   if e.get(k) is None]
        if missing:
            raise InputError(f"{effects_path}: effect {i} lacks {', '.join(missing)}")
    png = Path(png) if png else figure_path(effects_path, stale)
    groups = effect_groups(effects, stale=stale) + ([] if stale else split_groups(effects))

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    row_in, head_in, top_in = 0.16, 0.4, 1.25  # inches: a row, a panel heading, the title
    heights = [max(len(rows), 1) * row_in + head_in for _, rows in groups] or [head_in]
    fig = Figure(figsize=(12.0, top_in + sum(heights)), dpi=110)
    FigureCanvasAgg(fig)
    drawn: list[str] = []
    total = top_in + sum(heights)
    if not groups:
        fig.text(0.5, 0.5, f"no {'stale ' if stale else ''}effect in effects.json", ha="center", va="center")
    y_top = 1.0 - top_in / total
    for (title, rows), h in zip(groups, heights):
        axes_h = (h - head_in) / total
        bottom = y_top - h / total + 0.22 / total
        ax = fig.add_axes((0.30, bottom, 0.36, axes_h))
        drawn += _draw_panel(ax, title, rows)
        y_top -= h / total
    commit = str(effects.get("commit", "unknown"))[:12]
    n_stale = sum(len(g["effects"]) for g in effects.get("stale", []))
    if stale:
        commits = ", ".join(sorted({str(g["commit"])[:7] for g in effects.get("stale", [])}))
        heading = (f"STALE PnS effects (effects.json at {commit}): {n_stale} effects of earlier code ({commits}), "
                   "kept for the record, never read as evidence; the current ones are in effects.png")
    else:
        counts = {v: sum(e["verdict"] == v for e in effects.get("effects", [])) for v in VERDICT_COLOURS}
        heading = (f"PnS effects (effects.json at {commit}): " + ", ".join(f"{n} {v}" for v, n in counts.items())
                   + f" of {len(effects.get('effects', []))}"
                   + (f"; {n_stale} stale effects of earlier code are in {STALE_PNG}" if n_stale else ""))
    fig.text(0.01, 1.0 - 0.12 / total, heading + "\nrelative change in % of the treatment vs its baseline "
             "(negative = lower error), 95 % paired-t CI over seeds",
             fontsize=9, fontweight="bold", va="top")
    handles = [Line2D([], [], color=c, lw=2.6, label=v) for v, c in VERDICT_COLOURS.items()]
    if stale:
        handles.append(Line2D([], [], color=STALE_COLOUR, lw=2.6, label="stale (earlier code)"))
    elif effects.get("xk_share"):
        handles.append(Line2D([], [], color=XK_COLOUR, lw=2.6, label="effect left with X^K replaced by its mean"))
    handles += [Line2D([], [], ls="", marker="D", color="black", ms=4, label="paper's change"),
                Patch(color=_BAND, alpha=0.55, label="± equivalence margin (paper: no change)")]
    fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.01, 1.0 - 0.48 / total), ncol=len(handles),
               fontsize=7, frameon=False, handlelength=1.8, columnspacing=1.2)
    fig.text(0.01, 1.0 - 0.78 / total,
             "not competent: the arm without the change is not ≤ 0.9 × the best trivial baseline (baselines.json) on "
             "the same targets, so no conclusion is drawn from it.\nRight: mean [95 % CI] · n = seeds the CI rests "
             "on · needs = seeds_needed to detect the paper's change at the measured spread (80 % power; - without "
             "a paper number) · verdict.",
             fontsize=6.8, va="top", color="#404040")
    with atomic_open(png) as fh:
        fig.savefig(fh, format="png", metadata={"Software": None}, bbox_inches="tight", pad_inches=0.12)
    return drawn
