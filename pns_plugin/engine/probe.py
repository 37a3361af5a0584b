"""``probe``: where predecessors exist in a dataset, measured before any training (``pns probe``).

For every successor of a split (the agents PnS would trace for: every agent of a pedestrian scene, the target
of a vehicle sample), with the candidates and the frame the adapters give PnS (GATraj's 10 m box graph at the
last observed step; LAformer's valid agents of the sample), the probe measures, with the package's own
label code (:mod:`pns_plugin.core.labels`):

- d*, the distance from the successor's true position ``Y_t`` to the nearest candidate trace (the quantity
  Eq. 8's label is the arg-min of), and the fraction of steps under each of :data:`THRESHOLDS`;
- the **null**: the same successor's future against the candidates of *another* successor, from another
  scene, both in their own heading-aligned frames (:func:`~pns_plugin.core.probe.cross_scene_pairs`; the
  pairing is deterministic), ``P(real d* < null d*)`` with a bootstrap CI over successors and the excess
  fraction under each threshold;
- the fraction of steps where d* is below the successor's constant-velocity error at that step;
- trivial tracers scored against the labels (chance, nearest now, nearest ahead, CV-Eq.8), label
  stability, and a verdict (:data:`VERDICT_RULES`): predecessor structure present / weak / absent.

Both trace forms are measured: ``vertices`` (the paper's Eq. 8, what training uses by default) and
``polyline`` (the ``label_trace="polyline"`` extension). The verdict is the vertex form's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.geometry import to_successor_frame
from pns_plugin.core.labels import TRACE_FORMS, filter_candidates, heading_from_trace, last_valid, predecessor_labels
from pns_plugin.core.probe import (
    chance_hits,
    constant_velocity_future,
    cross_scene_pairs,
    cv_eq8,
    first_minimum,
    label_stability,
    nearest_ahead,
    nearest_now,
    null_partners,
)
from pns_plugin.data.types import AGENT_TYPES, SceneBatch, VehicleBatch

__all__ = [
    "THRESHOLDS", "PREDECESSOR_THRESHOLD", "VERDICT_RULES", "TRACERS", "ProbeGeometry", "ProbeReport",
    "geometry_of", "probe", "verdict_of", "tracer_counts", "add_tracer_counts", "format_tracing", "split_tracers",
    "predecessor_fraction", "exchanged", "trivial_tracers", "TRACER_KEYS", "DEFAULT_BOX", "neighbor_box",
]

#: d* thresholds (metres) at which the probe reports the fraction of steps (real, null, excess).
THRESHOLDS = (0.5, 1.0, 2.0)
#: A successor *has a predecessor* at a step when d* is at most this (metres); the strata of ``pns eval
#: --strata predecessor`` use it (a target with such steps for at least half its future).
PREDECESSOR_THRESHOLD = 1.0
#: The verdict, from ``P = P(real d* < null d*)`` (vertex form) and its 95 % bootstrap CI ``[lo, hi]``, and the
#: excess fraction under :data:`PREDECESSOR_THRESHOLD`. Calibrated on the generated world (reads *present*) and
#: on the same world with its candidates exchanged across scenes (reads *absent*); see ``docs/probe.md``.
VERDICT_RULES = {
    "present": "95 % CI lower bound of P(real < null) >= 0.54 and excess fraction of steps under 1 m >= 0.08",
    "absent": "95 % CI lower bound of P(real < null) <= 0.50 (no better than the null), or excess fraction of steps "
              "under 1 m < 0.02",
    "weak": "otherwise",
}
_PRESENT_P, _PRESENT_EXCESS, _ABSENT_P, _ABSENT_EXCESS = 0.54, 0.08, 0.50, 0.02
#: The trivial tracers, in report order: name → what it picks.
TRACERS = {
    "chance": "a candidate drawn uniformly (expected accuracy: mean of 1 / candidates over labelled steps)",
    "nearest_now": "the candidate nearest to the successor at the last observed step",
    "nearest_ahead": "the nearest candidate ahead along the successor's heading (else nearest_now)",
    "cv_eq8": "Eq. 8 applied to the successor's constant-velocity extrapolation (last observed displacement per step)",
}
#: Keys of :func:`tracer_counts` (``pns eval`` metrics) and the short names printed beside the top-1 accuracy.
TRACER_KEYS = {"tracer_cv_eq8_acc": "CV-Eq.8", "tracer_nearest_now_acc": "nearest now",
               "tracer_nearest_ahead_acc": "nearest ahead", "tracer_chance_acc": "chance"}
#: GATraj's neighbour box (half-width, metres): the candidates of a pedestrian successor.
DEFAULT_BOX = 10.0


def neighbor_box(model_spec: Any) -> float:
    """The neighbour box (metres) of a model's candidate rule: its ``neighbor_threshold`` argument, else
    :data:`DEFAULT_BOX` (a backbone without one, LAformer, never reads it). The one place every per-target
    recorder and trivial tracer of a model (``pns train``, ``pns eval``) takes it from."""
    return float(getattr(model_spec, "kwargs", {}).get("neighbor_threshold", DEFAULT_BOX))
_QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
_TYPE_NAMES = {v: k for k, v in AGENT_TYPES.items()}


@dataclass
class ProbeGeometry:
    """Successors, their candidates and one frame per successor, as the adapters hand them to PnS.

    Attributes:
        edges: successor→candidate pairs (``S`` successors, ``C`` candidate traces).
        successor_trace: ``[S, T_h, 2]``; successor_trace_mask: ``[S, T_h]`` bool or ``None``.
        candidate_trace: ``[C, T_h', 2]``; candidate_trace_mask: ``[C, T_h']`` bool or ``None``.
        successor_future: ``[S, T_f, 2]``; future_mask: ``[S, T_f]`` bool or ``None``.
        origin: ``[S, 2]`` and heading ``[S]`` (radians, finite): each successor's heading-aligned frame.
        agent_type: ``[S]`` long codes of :data:`~pns_plugin.data.types.AGENT_TYPES`.
        scene: ``[S]`` long scene of each successor (successors of one scene share it).
        sample_ids: ``S`` names.
    """

    edges: CandidateEdges
    successor_trace: Tensor
    successor_trace_mask: Tensor | None
    candidate_trace: Tensor
    candidate_trace_mask: Tensor | None
    successor_future: Tensor
    future_mask: Tensor | None
    origin: Tensor
    heading: Tensor
    agent_type: Tensor
    scene: Tensor
    sample_ids: list[str] = field(default_factory=list)

    @property
    def num_successors(self) -> int:
        return self.edges.num_successors


def geometry_of(batch: Any, neighbor_threshold: float = DEFAULT_BOX, build_edges: bool = True) -> ProbeGeometry | None:
    """The PnS geometry of one batch, or ``None`` for a batch type the probe does not know.

    - :class:`~pns_plugin.data.types.SceneBatch` (GATraj's adapter): every agent a successor; the
      candidates of ``i`` its neighbours in GATraj's graph (inclusive L∞ box of ``neighbor_threshold``
      metres at the last observed step, within the scene); absolute positions; the frame of ``i`` at its
      last position, along its last observed displacement (no rotation when it stands still).
    - :class:`~pns_plugin.data.types.VehicleBatch` (LAformer's adapter): the target a successor, every other
      agent with a valid observation a candidate; the target frame, which already is the target's
      heading-aligned frame (origin at the target now, heading along ``+y``).

    ``build_edges=False`` leaves the pairs empty (a caller that has them, e.g. from a model's forward).
    """
    if isinstance(batch, SceneBatch):
        obs = batch.obs
        n = obs.shape[0]
        if build_edges:
            from pns_backbones.common.neighbors import box_graph

            edges = CandidateEdges.from_edge_index(box_graph(batch.current, batch.batch, neighbor_threshold), n)
        else:
            edges = CandidateEdges(obs.new_zeros(0, dtype=torch.long), obs.new_zeros(0, dtype=torch.long), n, n)
        heading = torch.nan_to_num(heading_from_trace(obs), nan=0.0)
        ptr = batch.ptr.tolist()
        names = batch.scene_ids or [str(b) for b in range(batch.num_scenes)]
        ids = [f"{names[b]}#{a - ptr[b]}" for b in range(batch.num_scenes) for a in range(ptr[b], ptr[b + 1])]
        return ProbeGeometry(edges, obs, None, obs, None, batch.future, None, last_valid(obs), heading,
                             torch.full((n,), AGENT_TYPES["pedestrian"], dtype=torch.long), batch.batch.long(), ids)
    if isinstance(batch, VehicleBatch):
        b, a, t_h, _ = batch.agents.shape
        agent_mask = batch.agent_mask.bool()
        token_mask = agent_mask[:, 0].clone()
        token_mask[:, -1] = True  # as the adapter: the target is observed now
        is_candidate = agent_mask.any(dim=-1)
        is_candidate[:, 0] = False
        if build_edges:
            edges = CandidateEdges.from_dense_mask(is_candidate)
        else:
            empty = torch.zeros(0, dtype=torch.long, device=batch.agents.device)
            edges = CandidateEdges(empty, empty.clone(), b, b * a)
        future_mask = batch.future_mask.bool() if batch.future_mask is not None else None
        ids = list(batch.sample_ids) if batch.sample_ids else [str(i) for i in range(b)]
        return ProbeGeometry(edges, batch.agents[:, 0], token_mask, batch.agents.reshape(b * a, t_h, 2),
                             agent_mask.reshape(b * a, t_h), batch.future, future_mask,
                             torch.zeros(b, 2, dtype=batch.agents.dtype, device=batch.agents.device),
                             torch.full((b,), math.pi / 2, dtype=batch.agents.dtype, device=batch.agents.device),
                             batch.agent_type[:, 0].long(), torch.arange(b, device=batch.agents.device), ids)
    return None


def _filtered(g: ProbeGeometry, max_distance: float | None, field_of_view: float | None) -> ProbeGeometry:
    """``g`` with the candidate filter of appendix Table 10 applied (as ``PnSModule.filtered_edges``)."""
    if max_distance is None and field_of_view is None:
        return g
    heading = heading_from_trace(g.successor_trace, g.successor_trace_mask)
    edges = filter_candidates(g.edges, last_valid(g.successor_trace, g.successor_trace_mask),
                              last_valid(g.candidate_trace, g.candidate_trace_mask), heading, max_distance,
                              field_of_view)
    return _replace_edges(g, edges)


def _replace_edges(g: ProbeGeometry, edges: CandidateEdges, **changes: Any) -> ProbeGeometry:
    from dataclasses import replace

    return replace(g, edges=edges, **changes)


def _concat(parts: list[ProbeGeometry]) -> ProbeGeometry:
    """One geometry of every batch (candidate and scene indices offset)."""
    if not parts:
        raise InputError("probe: the split gave no batch")
    succ, cand, s_off, c_off, scene_off, scenes = [], [], 0, 0, 0, []
    for g in parts:
        succ.append(g.edges.successor_index + s_off)
        cand.append(g.edges.candidate_index + c_off)
        scenes.append(g.scene + scene_off)
        s_off += g.edges.num_successors
        c_off += g.edges.num_candidates
        scene_off += int(g.scene.max()) + 1 if g.scene.numel() else 0

    def cat(name: str, like: str | None = None) -> Tensor | None:
        values = [getattr(g, name) for g in parts]
        if all(v is None for v in values):
            return None
        ref = [getattr(g, like) for g in parts] if like else None
        return torch.cat([v if v is not None else torch.ones(r.shape[:2], dtype=torch.bool, device=r.device)
                          for v, r in zip(values, ref or values)])

    edges = CandidateEdges(torch.cat(succ), torch.cat(cand), s_off, c_off)
    return ProbeGeometry(
        edges, cat("successor_trace"), cat("successor_trace_mask", "successor_trace"), cat("candidate_trace"),
        cat("candidate_trace_mask", "candidate_trace"), cat("successor_future"), cat("future_mask", "successor_future"),
        cat("origin"), cat("heading"), cat("agent_type"), torch.cat(scenes),
        [i for g in parts for i in g.sample_ids])


def exchanged(g: ProbeGeometry) -> ProbeGeometry:
    """The negative control: every successor gets the candidates of another scene's successor (a fixed
    pairing, a third of the data away, so not the null's), moved from that successor's heading-aligned frame
    into its own. Everything is then expressed in each successor's own frame (origin 0, heading 0)."""
    eligible = g.edges.degree() > 0
    m = int(eligible.sum())
    partner = null_partners(g.scene, eligible, shift=max(1, m // 3))
    pairs, future, traces, masks = cross_scene_pairs(g.edges, partner, g.origin, g.heading, g.successor_future,
                                                     g.candidate_trace, g.candidate_trace_mask)
    own = to_successor_frame(g.successor_trace, g.origin, g.heading)
    zero = torch.zeros_like(g.origin)
    return _replace_edges(g, pairs, successor_trace=own, candidate_trace=traces, candidate_trace_mask=masks,
                          successor_future=future, origin=zero, heading=torch.zeros_like(g.heading))


# ----------------------------------------------------------------------------------------- measurements
_EDGE_CHUNK = 1 << 18


def _pair_distances(g: ProbeGeometry, distance: str, trace: str) -> Tensor:
    """``[E, T_f]`` φ of every pair (chunked over the pairs)."""
    from pns_plugin.core.labels import trace_distances

    e = g.edges
    parts = []
    for e0 in range(0, e.num_edges, _EDGE_CHUNK):
        sub = CandidateEdges(e.successor_index[e0 : e0 + _EDGE_CHUNK], e.candidate_index[e0 : e0 + _EDGE_CHUNK],
                             e.num_successors, e.num_candidates)
        parts.append(trace_distances(sub, g.successor_future, g.candidate_trace, g.candidate_trace_mask, distance,
                                     trace))
    if not parts:
        return g.successor_future.new_zeros(0, g.successor_future.shape[1])
    return torch.cat(parts)


def _null_d_star(g: ProbeGeometry, distance: str, trace: str) -> Tensor:
    """``[S, T_f]`` d* of the null (each successor against its partner's candidates), ``+inf`` without one."""
    from pns_plugin.core.labels import trace_distances

    degree = g.edges.degree()
    steps = g.future_mask.any(1) if g.future_mask is not None else torch.ones_like(degree, dtype=torch.bool)
    partner = null_partners(g.scene, (degree > 0) & steps)
    out = g.successor_future.new_full(g.successor_future.shape[:2], float("inf"))
    pairs_of = torch.where(partner >= 0, degree[partner.clamp(min=0)], torch.zeros_like(degree))
    cum = torch.cumsum(pairs_of, 0)
    start = 0
    while start < g.num_successors:
        base = int(cum[start - 1]) if start else 0
        stop = int(torch.searchsorted(cum, torch.tensor(base + _EDGE_CHUNK), right=True))
        stop = min(max(stop, start + 1), g.num_successors)
        chunk = torch.full_like(partner, -1)
        chunk[start:stop] = partner[start:stop]
        pairs, future, traces, masks = cross_scene_pairs(g.edges, chunk, g.origin, g.heading, g.successor_future,
                                                         g.candidate_trace, g.candidate_trace_mask)
        if pairs.num_edges:
            d = trace_distances(pairs, future, traces, masks, distance, trace)
            out = torch.minimum(out, first_minimum(d, pairs)[0])
        start = stop
    return out


def _bootstrap(wins: np.ndarray, counts: np.ndarray, resamples: int, seed: int) -> tuple[float, float]:
    """95 % percentile CI of ``Σ wins / Σ counts`` over successors resampled with replacement (numpy's
    ``default_rng(seed)``: the same inputs give the same interval)."""
    n = wins.shape[0]
    if n == 0 or counts.sum() == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = []
    for b0 in range(0, resamples, 100):
        idx = rng.integers(0, n, size=(min(100, resamples - b0), n))
        w, c = wins[idx].sum(1), counts[idx].sum(1)
        stats.append(w / np.maximum(c, 1))
    values = np.concatenate(stats)
    return float(np.quantile(values, 0.025)), float(np.quantile(values, 0.975))


def verdict_of(p_ci: tuple[float, float], excess: float) -> str:
    """:data:`VERDICT_RULES` applied to the CI of ``P(real < null)`` and the excess fraction under
    :data:`PREDECESSOR_THRESHOLD`; ``"absent"`` when nothing could be measured (NaN)."""
    lo = p_ci[0]
    if not (math.isfinite(lo) and math.isfinite(excess)):
        return "absent"
    if lo >= _PRESENT_P and excess >= _PRESENT_EXCESS:
        return "present"
    if lo <= _ABSENT_P or excess < _ABSENT_EXCESS:
        return "absent"
    return "weak"


def _fraction(mask: Tensor, valid: Tensor) -> float:
    n = int(valid.sum())
    return float((mask & valid).sum()) / n if n else float("nan")


def _quantiles(values: Tensor) -> dict[str, float]:
    if not values.numel():
        return {f"q{int(q * 100):02d}": float("nan") for q in _QUANTILES}
    qs = torch.quantile(values.double(), torch.tensor(_QUANTILES, dtype=torch.float64))
    return {f"q{int(q * 100):02d}": float(v) for q, v in zip(_QUANTILES, qs)}


def _cdf_curve(values: Tensor, points: int = 101) -> list[float]:
    """``points`` quantiles (0 … 1) of ``values``: the CDF, to redraw the figure from the JSON."""
    if not values.numel():
        return []
    sample = values.double()
    return [round(float(v), 4) for v in torch.quantile(sample, torch.linspace(0, 1, points, dtype=torch.float64))]


def _measure_form(g: ProbeGeometry, distance: str, trace: str, resamples: int, seed: int,
                  label_max_distance: float | None) -> dict[str, Any]:
    """Every number of one trace form (see the module docstring)."""
    s, t_f = g.successor_future.shape[:2]
    fmask = g.future_mask if g.future_mask is not None else torch.ones(s, t_f, dtype=torch.bool)
    labels = predecessor_labels(g.edges, g.successor_future, g.candidate_trace, g.candidate_trace_mask, fmask,
                                distance, label_max_distance, trace=trace)
    d_real = first_minimum(_pair_distances(g, distance, trace), g.edges)[0]  # [S, T_f]
    d_null = _null_d_star(g, distance, trace)
    valid = fmask & torch.isfinite(d_real)
    both = valid & torch.isfinite(d_null)
    # P(real < null), ties counted one half, per successor then bootstrapped over successors
    win = torch.where(d_real < d_null, 1.0, torch.where(d_real == d_null, 0.5, 0.0)).double()
    wins = (win * both).sum(1).numpy()
    counts = both.sum(1).numpy().astype(np.float64)
    keep = counts > 0
    p = float(wins.sum() / counts.sum()) if counts.sum() else float("nan")
    ci = _bootstrap(wins[keep], counts[keep], resamples, seed)
    under = {}
    for thr in THRESHOLDS:
        real = _fraction(d_real <= thr, both)
        null = _fraction(d_null <= thr, both)
        under[f"{thr:g}"] = {"real": real, "null": null, "excess": real - null}
    per_type = {}
    for code in sorted(set(g.agent_type.tolist())):
        rows = (g.agent_type == code)[:, None] & valid
        per_type[_TYPE_NAMES.get(code, str(code))] = {
            "steps": int(rows.sum()), **{f"{thr:g}": _fraction(d_real <= thr, rows) for thr in THRESHOLDS}}
    cv = constant_velocity_future(g.successor_trace, g.successor_trace_mask, t_f)
    diff = cv - g.successor_future
    cv_err = diff.norm(dim=-1) if distance == "l2" else diff.abs().sum(-1)
    below_cv = _fraction(d_real < cv_err, valid & torch.isfinite(cv_err))
    # trivial tracers against the labels
    labelled = labels >= 0
    n_lab = int(labelled.sum())
    now_pos = last_valid(g.successor_trace, g.successor_trace_mask)
    cand_pos = last_valid(g.candidate_trace, g.candidate_trace_mask)
    heading = heading_from_trace(g.successor_trace, g.successor_trace_mask)
    picks = {
        "nearest_now": nearest_now(g.edges, now_pos, cand_pos)[:, None].expand(-1, t_f),
        "nearest_ahead": nearest_ahead(g.edges, now_pos, _frame_heading(g, heading), cand_pos)[:, None].expand(-1, t_f),
        "cv_eq8": cv_eq8(g.edges, g.successor_trace, g.successor_trace_mask, g.candidate_trace,
                         g.candidate_trace_mask, t_f, distance, trace, label_max_distance),
    }
    chance, _ = chance_hits(g.edges, labels)
    tracers = {"chance": chance / n_lab if n_lab else float("nan")}
    for name, pick in picks.items():
        tracers[name] = float(((pick == labels) & labelled).sum()) / n_lab if n_lab else float("nan")
    same, counted = label_stability(labels)
    has_pred = _has_predecessor(d_real, fmask)
    return {
        "d_star": {**_quantiles(d_real[valid]), "mean": float(d_real[valid].double().mean()) if valid.any() else
                   float("nan"), "steps": int(valid.sum())},
        "d_star_null": {**_quantiles(d_null[both]), "steps": int(both.sum())},
        "p_real_below_null": p, "p_ci95": list(ci), "successors_in_null": int(keep.sum()),
        "under_threshold": under, "under_threshold_by_type": per_type,
        "below_cv_error": below_cv,
        "tracers": tracers, "labelled_steps": n_lab,
        "label_stability": same / counted if counted else float("nan"), "label_stability_n": counted,
        "targets_with_predecessor": float(has_pred.float().mean()) if has_pred.numel() else float("nan"),
        "verdict": verdict_of(ci, under[f"{PREDECESSOR_THRESHOLD:g}"]["excess"]),
        "cdf": {"real": _cdf_curve(d_real[both]), "null": _cdf_curve(d_null[both])},
    }


def _frame_heading(g: ProbeGeometry, observed: Tensor) -> Tensor:
    """The heading a tracer looks ahead along: the successor's last observed displacement, else its frame's."""
    return torch.where(torch.isnan(observed), g.heading, observed)


def _has_predecessor(d_star: Tensor, future_mask: Tensor) -> Tensor:
    """``[S]`` bool: d* ≤ :data:`PREDECESSOR_THRESHOLD` at no fewer than half of the valid future steps."""
    near = (d_star <= PREDECESSOR_THRESHOLD) & future_mask
    return near.sum(1) * 2 >= future_mask.sum(1).clamp(min=1)


def predecessor_fraction(g: ProbeGeometry, distance: str = "l2", trace: str = "vertices") -> Tensor:
    """``[S]`` the fraction of each successor's valid future steps with d* ≤ :data:`PREDECESSOR_THRESHOLD`
    (``pns eval --per-target``); NaN without a valid step."""
    s, t_f = g.successor_future.shape[:2]
    fmask = g.future_mask if g.future_mask is not None else torch.ones(s, t_f, dtype=torch.bool,
                                                                      device=g.successor_future.device)
    d = first_minimum(_pair_distances(g, distance, trace), g.edges)[0]
    near = ((d <= PREDECESSOR_THRESHOLD) & fmask).sum(1).double()
    n = fmask.sum(1).double()
    return torch.where(n > 0, near / n.clamp(min=1), torch.full_like(n, float("nan")))


# ----------------------------------------------------------------------------------------------- report
@dataclass
class ProbeReport:
    """What :func:`probe` measured; :meth:`to_dict` is ``probe.json``, :meth:`markdown` its text block."""

    dataset: str
    split: str
    data_spec: dict[str, Any]
    options: dict[str, Any]
    counts: dict[str, Any]
    forms: dict[str, dict[str, Any]]

    @property
    def verdict(self) -> str:
        """The vertex form's verdict (the labels training uses by default)."""
        return self.forms["vertices"]["verdict"] if "vertices" in self.forms else next(iter(self.forms.values()))[
            "verdict"]

    def to_dict(self) -> dict[str, Any]:
        return {"what": "pns probe: where predecessors exist (issue 36); see docs/probe.md",
                "dataset": self.dataset, "split": self.split, "verdict": self.verdict,
                "data_spec": self.data_spec, "options": self.options, "counts": self.counts,
                "declared": {"thresholds_m": list(THRESHOLDS), "predecessor_threshold_m": PREDECESSOR_THRESHOLD,
                             "verdict_rules": VERDICT_RULES, "tracers": TRACERS},
                "forms": self.forms}

    def markdown(self) -> str:
        """A markdown block: the verdict line, then one table per measure, both trace forms side by side."""
        forms = list(self.forms)
        c = self.counts
        head = f"### `pns probe` — {self.dataset}, {self.split} split"
        lines = [head, "",
                 f"**Predecessor structure: {self.verdict}** (vertex form, the labels training uses; rules: present if "
                 f"{VERDICT_RULES['present']}; absent if {VERDICT_RULES['absent']}).", "",
                 f"{c['successors']} successors ({c['successors_with_candidates']} with a candidate), {c['pairs']} "
                 f"successor-candidate pairs, {c['mean_candidates']:.1f} candidates per successor on average; "
                 f"candidates: {self.options['candidates']}.", "",
                 "| measure | " + " | ".join(forms) + " |", "|---|" + "---|" * len(forms)]

        def row(label: str, fn) -> None:
            lines.append(f"| {label} | " + " | ".join(fn(self.forms[f]) for f in forms) + " |")

        row("verdict", lambda f: f["verdict"])
        row("P(real d* < null d*) [95 % CI]", lambda f: f"{f['p_real_below_null']:.3f} [{f['p_ci95'][0]:.3f}, "
                                                        f"{f['p_ci95'][1]:.3f}]")
        row("d* median (q25–q75), m", lambda f: f"{f['d_star']['q50']:.2f} ({f['d_star']['q25']:.2f}–"
                                               f"{f['d_star']['q75']:.2f})")
        row("null d* median, m", lambda f: f"{f['d_star_null']['q50']:.2f}")
        for thr in THRESHOLDS:
            key = f"{thr:g}"
            row(f"steps with d* ≤ {key} m: real / null (excess)",
                lambda f, k=key: f"{f['under_threshold'][k]['real']:.3f} / {f['under_threshold'][k]['null']:.3f} "
                                 f"({f['under_threshold'][k]['excess']:+.3f})")
        row("steps with d* < CV error", lambda f: f"{f['below_cv_error']:.3f}")
        for name in TRACERS:
            row(f"tracer {name}", lambda f, n=name: f"{f['tracers'][n]:.3f}")
        row("label stability (last = first)", lambda f: f"{f['label_stability']:.3f}")
        row(f"targets with d* ≤ {PREDECESSOR_THRESHOLD:g} m for ≥ half their future",
            lambda f: f"{f['targets_with_predecessor']:.3f}")
        types = self.forms[forms[0]]["under_threshold_by_type"]
        form = "vertex" if forms[0] == "vertices" else forms[0]
        lines += ["", f"Fraction of steps with d* under each threshold, by successor type ({form} form):", "",
                  "| type | steps | " + " | ".join(f"≤ {t:g} m" for t in THRESHOLDS) + " |",
                  "|---|---|" + "---|" * len(THRESHOLDS)]
        for name, v in types.items():
            lines.append(f"| {name} | {v['steps']} | " + " | ".join(f"{v[f'{t:g}']:.3f}" for t in THRESHOLDS) + " |")
        return "\n".join(lines) + "\n"


def probe(
    data_spec,
    split: str = "test",
    *,
    distance: str = "l2",
    forms: tuple[str, ...] = TRACE_FORMS,
    exchange: bool = False,
    neighbor_threshold: float = DEFAULT_BOX,
    max_distance: float | None = None,
    field_of_view: float | None = None,
    label_max_distance: float | None = None,
    resamples: int = 1000,
    seed: int = 0,
    progress: bool = False,
) -> ProbeReport:
    """Measure where predecessors exist in one split, without training (see the module docstring).

    Args:
        data_spec: a :class:`~pns_plugin.data.spec.DataSpec` (any registered dataset and data flags).
            Argoverse 1 with ``targets="all"`` probes every complete vehicle of the split as a successor, on
            every split (``pns train`` evaluates the AGENT on val/test).
        split: ``train``, ``val`` or ``test``.
        distance: φ of the labels (``"l2"``, ``"l1"``).
        forms: trace forms measured (:data:`~pns_plugin.core.labels.TRACE_FORMS`).
        exchange: the negative control (:func:`exchanged`): candidates exchanged across scenes first.
        neighbor_threshold: GATraj's neighbour box for scene data (metres).
        max_distance, field_of_view: the optional candidate filter of appendix Table 10.
        label_max_distance: the ``label_max_distance`` extension (steps beyond it have no label).
        resamples, seed: the bootstrap of ``P(real < null)``.
        progress: a progress bar over the batches.
    """
    for form in forms:
        if form not in TRACE_FORMS:
            raise InputError(f"probe: trace form must be one of {list(TRACE_FORMS)}, got {form!r}")
    if distance not in ("l2", "l1"):
        raise InputError(f"probe: distance must be 'l2' or 'l1', got {distance!r}")
    parts = []
    for batch in _batches(data_spec, split, progress):
        g = geometry_of(batch, neighbor_threshold)
        if g is None:
            raise InputError(f"probe: {data_spec.dataset} gives {type(batch).__name__} batches; the probe reads "
                             f"SceneBatch and VehicleBatch")
        parts.append(_filtered(g, max_distance, field_of_view))
    g = _concat(parts)
    if exchange:
        g = exchanged(g)
    degree = g.edges.degree()
    counts = {"successors": g.num_successors, "successors_with_candidates": int((degree > 0).sum()),
              "pairs": g.edges.num_edges, "mean_candidates": float(degree.double().mean()) if degree.numel() else 0.0,
              "scenes": int(torch.unique(g.scene).numel()), "future_steps": int(g.successor_future.shape[1]),
              "observed_steps": int(g.successor_trace.shape[1])}
    kind = "scene" if data_spec.kind == "scene" else "vehicle"
    candidates = (f"GATraj's neighbour box (L∞ ≤ {neighbor_threshold:g} m at the last observed step, same scene)"
                  if kind == "scene" else "every other agent of the sample with a valid observation (LAformer)")
    if max_distance is not None or field_of_view is not None:
        candidates += f", filtered (max_distance {max_distance}, field_of_view {field_of_view})"
    if exchange:
        candidates += "; EXCHANGED across scenes (negative control)"
    options = {"distance": distance, "forms": list(forms), "exchange": exchange, "candidates": candidates,
               "neighbor_threshold": neighbor_threshold if kind == "scene" else None, "max_distance": max_distance,
               "field_of_view": field_of_view, "label_max_distance": label_max_distance,
               "bootstrap": {"resamples": resamples, "seed": seed, "over": "successors"},
               "null": "each successor's future against the candidates of the successor half the eligible list away "
                       "(next one from another scene), both in their own heading-aligned frames"}
    measured = {form: _measure_form(g, distance, form, resamples, seed, label_max_distance) for form in forms}
    label = data_spec.dataset + (f"/{data_spec.subset}" if data_spec.dataset == "eth_ucy" else "")
    return ProbeReport(label + (" (candidates exchanged)" if exchange else ""), split, data_spec.to_dict(), options,
                       counts, measured)


def _batches(data_spec, split: str, progress: bool):
    """The split's batches in their order (the evaluation loader; Argoverse 1 ``targets="all"``: every complete
    vehicle of the split)."""
    if data_spec.dataset == "argoverse1" and data_spec.targets == "all" and split != "train":
        from pns_plugin.data.errors import EmptySplitError
        from pns_plugin.data.vehicle.argoverse1 import load_argoverse1
        from pns_plugin.data.vehicle.dataset import collate_vehicle

        samples, _ = load_argoverse1(split, data_spec.data_root, rate_hz=data_spec.rate_hz, progress=progress,
                                     limit=data_spec.limit, targets="all", eval_targets="all", map_source=data_spec.map)
        if not samples:
            raise EmptySplitError("no usable sample", split=split)
        for b0 in range(0, len(samples), data_spec.batch_size):
            yield collate_vehicle(samples[b0 : b0 + data_spec.batch_size])
        return
    from pns_plugin.data.registry import build_loader

    yield from build_loader(data_spec, split, train=False, progress=progress)


# --------------------------------------------------------------------------- tracers beside a model's accuracy
def _tracer_counts(g: ProbeGeometry, edges: CandidateEdges, labels: Tensor, distance: str, trace: str,
                   label_max_distance: float | None) -> dict[str, tuple[float, int]]:
    """``{key: (hits, labelled steps)}`` of each trivial tracer of :data:`TRACER_KEYS` against ``labels [S, T_f]``."""
    t_f = labels.shape[1]
    labelled = labels >= 0
    n = int(labelled.sum())
    now_pos = last_valid(g.successor_trace, g.successor_trace_mask)
    cand_pos = last_valid(g.candidate_trace, g.candidate_trace_mask)
    heading = _frame_heading(g, heading_from_trace(g.successor_trace, g.successor_trace_mask))
    picks = {
        "tracer_cv_eq8_acc": cv_eq8(edges, g.successor_trace, g.successor_trace_mask, g.candidate_trace,
                                    g.candidate_trace_mask, t_f, distance, trace, label_max_distance),
        "tracer_nearest_now_acc": nearest_now(edges, now_pos, cand_pos)[:, None],
        "tracer_nearest_ahead_acc": nearest_ahead(edges, now_pos, heading, cand_pos)[:, None],
    }
    out = {key: (float(((pick == labels) & labelled).sum()), n) for key, pick in picks.items()}
    out["tracer_chance_acc"] = (chance_hits(edges, labels)[0], n)
    return out


def tracer_counts(batch: Any, output: Any, distance: str = "l2", trace: str = "vertices",
                  label_max_distance: float | None = None) -> dict[str, tuple[float, int]]:
    """``{key: (hits, labelled steps)}`` of each trivial tracer on one evaluated batch, against the labels the
    model's PnS computed (``output``: its :class:`~pns_plugin.core.module.PnSOutput`, whose ``edges`` are the
    pairs it scored): the same steps as ``pns_top1_acc``. Keys: :data:`TRACER_KEYS`. ``{}`` for a batch type
    the probe does not know or an output without labels."""
    labels = getattr(output, "labels", None)
    g = geometry_of(batch, build_edges=False)
    if labels is None or g is None:
        return {}
    edges = output.edges
    if edges.num_successors != g.num_successors or edges.num_candidates != g.candidate_trace.shape[0]:
        return {}
    return _tracer_counts(g, edges, labels, distance, trace, label_max_distance)


def trivial_tracers(data_spec, split: str = "test", pns: Any = None,
                    neighbor_threshold: float = DEFAULT_BOX) -> dict[str, float]:
    """The trivial tracers' accuracies (:data:`TRACER_KEYS`) on one split, from the data alone: the candidates
    (GATraj's box graph, LAformer's valid agents, then ``pns``'s Table 10 filter) and the labels (``pns``'s φ,
    ``label_max_distance`` and ``label_trace``) that a model with PnS configuration ``pns`` (a
    :class:`~pns_plugin.core.config.PnSConfig` or its dict; default the extended form) is scored on, so they sit
    beside its ``pns_top1_acc`` (``pns train``, ``pns demo``) without another forward pass."""
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.metrics import MetricAccumulator

    cfg = pns if isinstance(pns, PnSConfig) else (PnSConfig.from_dict(pns) if pns else PnSConfig())
    acc = MetricAccumulator()
    for batch in build_loader(data_spec, split, train=False, progress=False):  # the batches a model is scored on
        g = geometry_of(batch, neighbor_threshold)
        if g is None:
            return {}
        g = _filtered(g, cfg.max_distance, cfg.field_of_view)
        labels = predecessor_labels(g.edges, g.successor_future, g.candidate_trace, g.candidate_trace_mask,
                                    g.future_mask, cfg.distance, cfg.label_max_distance, trace=cfg.label_trace)
        for key, (hits, n) in _tracer_counts(g, g.edges, labels, cfg.distance, cfg.label_trace,
                                             cfg.label_max_distance).items():
            acc.add(key, hits, n)
    return acc.compute()


def add_tracer_counts(acc: Any, batch: Any, output: Any, model: Any) -> None:
    """Add :func:`tracer_counts` of one batch to a :class:`~pns_plugin.engine.metrics.MetricAccumulator`, with the
    label settings of ``model``'s PnS (φ, ``label_max_distance``, ``label_trace``)."""
    config = model.get_submodule("pns").config
    counts = tracer_counts(batch, output, config.distance, getattr(config, "label_trace", "vertices"),
                           config.label_max_distance)
    for key, (hits, n) in counts.items():
        acc.add(key, hits, n)


def split_tracers(metrics: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(metrics without the tracer keys, the tracer keys)``: the metrics keep the keys a training's evaluation
    has (and the line ``pns eval`` prints); the tracers are printed and saved beside them."""
    return ({k: v for k, v in metrics.items() if k not in TRACER_KEYS},
            {k: v for k, v in metrics.items() if k in TRACER_KEYS})


def format_tracing(metrics: dict[str, Any]) -> str | None:
    """``"tracing top-1 0.8173; CV-Eq.8 0.8310; nearest now 0.4020; nearest ahead 0.5120; chance 0.1500"`` from
    an evaluation's metrics, or ``None`` without ``pns_top1_acc``. Has no ``=`` (the metrics line does)."""
    if "pns_top1_acc" not in metrics:
        return None
    parts = [f"tracing top-1 {metrics['pns_top1_acc']:.4f}"]
    parts += [f"{name} {metrics[key]:.4f}" for key, name in TRACER_KEYS.items() if key in metrics]
    return "; ".join(parts)
