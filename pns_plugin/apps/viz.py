"""Matplotlib figures for scenes, predecessor probabilities and training curves.

matplotlib is imported lazily inside the functions (importing this module has no side effects);
when no display is available the non-interactive ``Agg`` backend is selected. Every function takes
plain numpy arrays or torch tensors.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from pns_plugin.core.errors import InputError

if TYPE_CHECKING:
    from pns_plugin.apps.plot_sample import SampleFigure

__all__ = [
    "plot_scene",
    "plot_predecessor_heatmap",
    "plot_training_curves",
    "save_figure",
    "new_figure",
    "plot_world_scene",
    "plot_sample_panel",
    "plot_sample",
]

_SUCCESSOR = "#d62728"
_PREDECESSOR = "#1f77b4"
_MODES = "#ff7f0e"
_OTHERS = "#7f7f7f"
#: corridor colours of :func:`plot_world_scene` (none of them red, blue or orange)
_CORRIDORS = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")


def _pyplot():
    import matplotlib

    if not os.environ.get("DISPLAY") and not os.environ.get("MPLBACKEND"):
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _np(x, name: str, ndim: int | None = None) -> np.ndarray | None:
    if x is None:
        return None
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x, dtype=np.float64)
    if ndim is not None and arr.ndim != ndim:
        raise InputError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    return arr


def new_figure(ncols: int = 1, nrows: int = 1, size: tuple[float, float] = (6.0, 6.0)):
    """``(fig, axes)`` with ``size`` per panel (``axes`` is a single Axes for one panel)."""
    plt = _pyplot()
    return plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows), squeeze=True)


def plot_scene(
    ax,
    obs,
    future=None,
    successor: int = 0,
    modes=None,
    mode_probs=None,
    predecessors: Sequence[tuple[int, float]] | None = None,
    title: str | None = None,
    show_other_futures: bool = False,
):
    """Draw one scene around a successor.

    Args:
        ax: matplotlib Axes.
        obs: ``[N, T_h, 2]`` observed positions of every agent.
        future: ``[N, T_f, 2]`` ground-truth futures, or ``None``.
        successor: row of the successor in ``obs``.
        modes: ``[M, T_f, 2]`` predicted trajectories of the successor, or ``None``.
        mode_probs: ``[M]`` probabilities of the modes (line opacity), or ``None`` (uniform).
        predecessors: ``[(agent_index, probability), ...]`` to highlight (e.g. the top-K of the
            tracer), or ``None``.
        title: axes title.
        show_other_futures: also draw the other agents' futures (faint dotted).
    Returns:
        ``ax``.
    """
    obs = _np(obs, "obs", 3)
    fut = _np(future, "future", 3)
    n = obs.shape[0]
    if not 0 <= successor < max(n, 1) and n:
        raise InputError(f"successor {successor} out of range for {n} agents")
    for i in range(n):
        if i == successor:
            continue
        ax.plot(obs[i, :, 0], obs[i, :, 1], color=_OTHERS, alpha=0.35, lw=1.0, zorder=1)
        ax.scatter(obs[i, -1, 0], obs[i, -1, 1], color=_OTHERS, alpha=0.45, s=8, zorder=1)
        if show_other_futures and fut is not None:
            ax.plot(fut[i, :, 0], fut[i, :, 1], color=_OTHERS, alpha=0.25, lw=0.8, ls=":", zorder=1)
    if n:
        ax.plot([], [], color=_OTHERS, alpha=0.5, lw=1.0, label="other agents (observed)")
    if modes is not None:
        m = _np(modes, "modes", 3)
        probs = (
            _np(mode_probs, "mode_probs", 1)
            if mode_probs is not None
            else np.full(len(m), 1.0 / max(len(m), 1))
        )
        if len(probs) != len(m):
            raise InputError(f"mode_probs has {len(probs)} entries for {len(m)} modes")
        top = probs.max() if len(probs) else 1.0
        start = obs[successor, -1] if n else np.zeros(2)
        for k in range(len(m)):
            alpha = 0.15 + 0.8 * float(probs[k] / top) if top > 0 else 0.5
            line = np.concatenate([start[None], m[k]], axis=0)
            ax.plot(line[:, 0], line[:, 1], color=_MODES, alpha=alpha, lw=1.0, zorder=3)
            ax.scatter(m[k, -1, 0], m[k, -1, 1], color=_MODES, alpha=alpha, s=10, zorder=3)
        if len(m):
            ax.plot([], [], color=_MODES, lw=1.0, label=f"{len(m)} predicted modes (opacity ∝ prob.)")
    if predecessors:
        for rank, (idx, prob) in enumerate(predecessors):
            idx = int(idx)
            if not 0 <= idx < n:
                continue
            tr = obs[idx]
            ax.plot(
                tr[:, 0],
                tr[:, 1],
                color=_PREDECESSOR,
                lw=2.2,
                alpha=0.9,
                zorder=4,
                label="predecessor (observed)" if rank == 0 else None,
            )
            ax.annotate(
                "",
                xy=tr[-1],
                xytext=tr[-2],
                zorder=4,
                arrowprops={"arrowstyle": "->", "color": _PREDECESSOR, "lw": 1.5},
            )
            ax.annotate(
                f"#{idx}  p={float(prob):.2f}",
                tr[-1],
                textcoords="offset points",
                xytext=(6, 6 + 16 * rank),
                color=_PREDECESSOR,
                fontsize=8,
                zorder=6,
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": _PREDECESSOR, "alpha": 0.8},
            )
    if n:
        tr = obs[successor]
        ax.plot(tr[:, 0], tr[:, 1], color=_SUCCESSOR, lw=2.8, zorder=5, label="successor (observed)")
        ax.scatter(tr[-1, 0], tr[-1, 1], color=_SUCCESSOR, s=30, zorder=6, edgecolor="k", linewidths=0.5)
        if fut is not None:
            gt = np.concatenate([tr[-1:], fut[successor]], axis=0)
            ax.plot(
                gt[:, 0],
                gt[:, 1],
                color=_SUCCESSOR,
                lw=1.8,
                ls="--",
                zorder=5,
                label="successor (ground truth)",
            )
            ax.scatter(gt[-1, 0], gt[-1, 1], color=_SUCCESSOR, marker="x", s=40, zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.25)
    if title:
        ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    return ax


def plot_predecessor_heatmap(
    ax, probs, candidate_labels: Sequence[str] | None = None, true_labels=None, title: str | None = None
):
    """Heat map of predecessor probabilities ``probs [C, T_f]`` (candidates × future steps).

    ``true_labels [T_f]``: row (candidate position, ``-1`` = none) of the true predecessor at each
    step, marked with a red box. Zero candidates give an annotated empty panel.
    """
    p = _np(probs, "probs", 2)
    c, t_f = p.shape
    labels = list(candidate_labels) if candidate_labels is not None else [str(i) for i in range(c)]
    if len(labels) != c:
        raise InputError(f"{len(labels)} candidate labels for {c} candidates")
    if c == 0:
        ax.text(0.5, 0.5, "no candidates", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlim(-0.5, max(t_f, 1) - 0.5)
        ax.set_xlabel("future step")
        ax.set_yticks([])
    else:
        im = ax.imshow(
            p,
            aspect="auto",
            origin="upper",
            cmap="viridis",
            vmin=0.0,
            vmax=max(1e-9, float(p.max())),
            interpolation="nearest",
        )
        ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="P(predecessor)")
        ax.set_yticks(range(c))
        ax.set_yticklabels(labels, fontsize=7)
        ax.set_xticks(range(t_f))
        ax.set_xticklabels([str(t + 1) for t in range(t_f)], fontsize=7)
        ax.set_xlabel("future step")
        ax.set_ylabel("candidate")
        if true_labels is not None:
            true = _np(true_labels, "true_labels", 1).astype(int)
            first = True
            for t, row in enumerate(true):
                if 0 <= row < c:
                    ax.add_patch(_rect(t, row, first))
                    first = False
            if not first:
                ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def _rect(t, row, label):
    from matplotlib.patches import Rectangle

    return Rectangle(
        (t - 0.5, row - 0.5),
        1,
        1,
        fill=False,
        ec=_SUCCESSOR,
        lw=2.0,
        label="true predecessor" if label else None,
    )


def plot_training_curves(
    ax,
    histories: Mapping[str, Sequence[Mapping[str, Any]]],
    key: str = "loss",
    x_key: str = "epoch",
    title: str | None = None,
):
    """One line per run: ``histories[run]`` is a list of dicts (one per epoch/eval) holding ``key``.

    Entries without ``key`` (or with a non-finite value) are skipped; the x axis is ``x_key`` when
    the entries have it, else the entry's position.
    """
    drawn = 0
    for name, hist in histories.items():
        xs, ys = [], []
        for i, entry in enumerate(hist):
            if key not in entry or entry[key] is None:
                continue
            y = float(entry[key])
            if not np.isfinite(y):
                continue
            xs.append(float(entry.get(x_key, i)))
            ys.append(y)
        if ys:
            ax.plot(xs, ys, marker="o" if len(ys) < 30 else None, ms=3, lw=1.4, label=str(name))
            drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, f"no '{key}' values", ha="center", va="center", transform=ax.transAxes)
    else:
        ax.legend(fontsize=8)
    ax.set_xlabel(x_key)
    ax.set_ylabel(key)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> str:
    """Write ``fig`` as a PNG at ``path`` atomically (:func:`~pns_plugin.utils.atomic.atomic_open`) and close it."""
    from pns_plugin.utils.atomic import atomic_open

    plt = _pyplot()
    path = os.fspath(path)
    try:
        with atomic_open(path) as fh:
            fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def plot_world_scene(
    window_set, index: int, path: str | os.PathLike, successor: int | None = None, modes=None, mode_probs=None
) -> str:
    """Draw scene ``index`` of a generated world (or any ``WindowSet``-like object) to ``path``.

    Left: the whole scene — every agent's observed track (solid) and future (dotted), coloured by
    corridor, key successors' / predecessors' ends marked. Right: the successor (default: the first
    agent that turns during its future, else agent 0) with its ground truth, its world-labelled
    predecessors and, if given, predicted ``modes``.
    """
    positions = _np(window_set.positions, "positions", 3)
    offsets = np.asarray(window_set.offsets)
    obs_len = int(getattr(window_set, "obs_len", 8))
    a, b = int(offsets[index]), int(offsets[index + 1])
    pos = positions[a:b]
    obs, fut = pos[:, :obs_len], pos[:, obs_len:]
    ids = getattr(window_set, "predecessor_ids", None)
    ids = np.asarray(ids)[a:b] if ids is not None else None
    ids = np.where(ids >= 0, ids - a, -1) if ids is not None else None
    corridor = getattr(window_set, "corridor", None)
    corridor = np.asarray(corridor)[a:b] if corridor is not None else np.full(b - a, -1)
    turning = getattr(window_set, "turn_in_future", None)
    turning = np.asarray(turning)[a:b] if turning is not None else np.zeros(b - a, bool)
    role = getattr(window_set, "role", None)
    role = np.asarray(role)[a:b] if role is not None else np.zeros(b - a, np.int8)
    if successor is None:
        cand = np.flatnonzero(turning & (role == 1))
        cand = cand if cand.size else np.flatnonzero(turning)
        successor = int(cand[0]) if cand.size else 0

    fig, (left, right) = new_figure(ncols=2, size=(6.5, 6.0))
    corr_ids = sorted({int(c) for c in corridor if c >= 0})
    colour = {c: _CORRIDORS[k % len(_CORRIDORS)] for k, c in enumerate(corr_ids)}
    for i in range(b - a):
        col = colour.get(int(corridor[i]), _OTHERS)
        lw = 1.8 if corridor[i] >= 0 else 1.0
        left.plot(obs[i, :, 0], obs[i, :, 1], color=col, lw=lw, alpha=0.9)
        left.plot(
            np.r_[obs[i, -1, 0], fut[i, :, 0]],
            np.r_[obs[i, -1, 1], fut[i, :, 1]],
            color=col,
            lw=1.0,
            ls=":",
            alpha=0.7,
        )
        left.scatter(obs[i, -1, 0], obs[i, -1, 1], color=col, s=14, zorder=3)
        if role[i] == 1:
            left.annotate("S", obs[i, -1], xytext=(4, -9), textcoords="offset points", fontsize=7, color=col)
        elif role[i] == 2:
            left.annotate("P", obs[i, -1], xytext=(4, 3), textcoords="offset points", fontsize=7, color=col)
    for k, c in enumerate(corr_ids):
        left.plot([], [], color=colour[c], lw=1.8, label=f"corridor {k} walkers")
    if (corridor < 0).any():
        left.plot([], [], color=_OTHERS, lw=1.0, label="distractors")
    left.plot([], [], color="k", lw=1.0, ls=":", label="future (hidden from the model)")
    left.scatter(
        obs[successor, -1, 0],
        obs[successor, -1, 1],
        s=120,
        facecolor="none",
        edgecolor=_SUCCESSOR,
        lw=1.5,
        zorder=4,
        label="successor shown right",
    )
    left.set_aspect("equal", adjustable="datalim")
    left.grid(True, alpha=0.25)
    left.legend(fontsize=7, loc="best", framealpha=0.8)
    left.set_xlabel("x [m]")
    left.set_ylabel("y [m]")
    has_pred = getattr(window_set, "has_predecessor", None)
    tag = ""
    if has_pred is not None:
        tag = " (predecessors visible)" if bool(np.asarray(has_pred)[index]) else " (no predecessor)"
    sid = getattr(window_set, "scene_ids", None)
    name = sid[index] if sid is not None else f"scene {index}"
    left.set_title(
        f"{name}{tag}: S = key successor, P = key predecessor\nsolid = observed 8 steps, dotted = future 12",
        fontsize=9,
    )

    preds = None
    if ids is not None:
        row = ids[successor]
        uniq, counts = np.unique(row[row >= 0], return_counts=True)
        preds = [(int(u), float(c) / len(row)) for u, c in zip(uniq, counts)]
    plot_scene(
        right,
        obs,
        fut,
        successor=successor,
        modes=modes,
        mode_probs=mode_probs,
        predecessors=preds,
        title=f"successor #{successor} (red) and the predecessors it follows (blue)\n"
        "p = share of its future steps labelled with that predecessor",
    )
    # zoom on the successor, its future and its predecessors (square box, equal aspect)
    focus = [obs[successor], fut[successor]] + [obs[p] for p, _ in (preds or [])]
    if modes is not None:
        focus.append(_np(modes, "modes", 3).reshape(-1, 2))
    pts = np.concatenate(focus, axis=0)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    half = 0.5 * float((pts.max(0) - pts.min(0)).max()) * 1.15 + 1.0
    right.set_aspect("equal", adjustable="box")
    right.set_xlim(centre[0] - half, centre[0] + half)
    right.set_ylim(centre[1] - half, centre[1] + half)
    return save_figure(fig, path)


# ---------------------------------------------------------------------------- one sample (pns plot-sample)
_LANES = "#b4b4b4"
_NEIGHBOURS = "#3f6f8f"
_TRUE_PRED = "#2ca02c"


def _runs(mask: np.ndarray) -> list[slice]:
    """Contiguous runs of True in the 1-D bool ``mask`` as slices."""
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            runs.append(slice(start, i))
            start = None
    if start is not None:
        runs.append(slice(start, len(mask)))
    return runs


def _track(ax, points: np.ndarray, mask: np.ndarray | None, **style) -> bool:
    """Plot the valid runs of ``points [T, 2]`` (one legend entry at most); ``False`` if none is valid."""
    mask = np.ones(len(points), bool) if mask is None else np.asarray(mask, bool)
    label = style.pop("label", None)
    drawn = False
    for run in _runs(mask):
        ax.plot(points[run, 0], points[run, 1], label=None if drawn else label, **style)
        drawn = True
    return drawn


def plot_sample_panel(
    ax,
    history,
    history_mask=None,
    *,
    target: int = 0,
    future=None,
    future_mask=None,
    neighbour_futures=None,
    lanes=None,
    lane_mask=None,
    lane_label: str = "lane centre lines",
    modes=None,
    mode_probs=None,
    predecessors: Sequence[tuple[int, float]] | None = None,
    step: int | None = None,
    true_predecessor: int | None = None,
    title: str | None = None,
    focus_radius: float = 30.0,
    min_half_width: float = 10.0,
):
    """Draw one sample: its lanes, the target's history and future, its neighbours, predicted modes and
    the top predecessors at one future step. Every coordinate is in metres, in one frame.

    Args:
        ax: matplotlib Axes.
        history: ``[A, T_h, 2]`` observed positions of every agent (the target is row ``target``).
        history_mask: ``[A, T_h]`` bool valid observations (default: all valid).
        target: row of the target in ``history``.
        future: ``[T_f, 2]`` the target's ground-truth future, or ``None``.
        future_mask: ``[T_f]`` bool valid future steps (default: all valid).
        neighbour_futures: ``[A, T_f, 2]`` every agent's future (scene data), drawn faint, or ``None``.
        lanes: ``[M, P, 2]`` lane (or road) centre-line points, or ``None``; ``lane_mask [M, P]``.
        lane_label: legend entry of the lanes (say what they are: HD lanes, road centre lines …).
        modes: ``[K, T_f, 2]`` predicted trajectories of the target; ``mode_probs [K]`` their
            probabilities (the colour; uniform when ``None``).
        predecessors: ``[(row, probability), ...]`` the predecessors chosen at future step ``step``.
        step: 0-based future step of ``predecessors`` (marked on the future and the modes).
        true_predecessor: row of the labelled (generated-data) predecessor at ``step``, or ``None``.
        title: axes title.
        focus_radius: neighbours whose last position lies within this distance (m) of the target's
            are kept inside the view; the view is a square around the target and what it predicts,
            at least ``2 · min_half_width`` metres wide.
    Returns:
        ``ax``.
    """
    hist = _np(history, "history", 3)
    a, t_h = hist.shape[:2]
    hmask = np.ones((a, t_h), bool) if history_mask is None else np.asarray(
        history_mask.detach().cpu() if hasattr(history_mask, "detach") else history_mask, bool)
    if hmask.shape != (a, t_h):
        raise InputError(f"history_mask must have shape {(a, t_h)}, got {hmask.shape}")
    if not 0 <= target < a:
        raise InputError(f"target {target} out of range for {a} agents")
    fut = _np(future, "future", 2)
    fmask = None
    if fut is not None:
        fmask = np.ones(len(fut), bool) if future_mask is None else np.asarray(
            future_mask.detach().cpu() if hasattr(future_mask, "detach") else future_mask, bool)
    now = hist[target, -1] if hmask[target, -1] else hist[target][hmask[target]][-1]
    focus = [hist[target][hmask[target]], now[None]]

    # lanes: thin grey lines, one LineCollection
    if lanes is not None:
        from matplotlib.collections import LineCollection

        ln = _np(lanes, "lanes", 3)
        lm = np.ones(ln.shape[:2], bool) if lane_mask is None else np.asarray(
            lane_mask.detach().cpu() if hasattr(lane_mask, "detach") else lane_mask, bool)
        segments = [ln[m][run] for m in range(len(ln)) for run in _runs(lm[m]) if run.stop - run.start > 1]
        if segments:
            ax.add_collection(LineCollection(segments, colors=_LANES, linewidths=0.6, alpha=0.8, zorder=0))
            ax.plot([], [], color=_LANES, lw=0.8, label=f"{lane_label} ({len(segments)} segments)")

    # neighbours: lighter, history solid (future dotted where known)
    first = True
    for i in range(a):
        if i == target or not hmask[i].any():
            continue
        drawn = _track(ax, hist[i], hmask[i], color=_NEIGHBOURS, lw=1.1, alpha=0.55, zorder=1,
                       label="neighbours (history)" if first else None)
        if drawn and hmask[i, -1]:
            ax.scatter(hist[i, -1, 0], hist[i, -1, 1], color=_NEIGHBOURS, alpha=0.6, s=10, zorder=1)
            if np.hypot(*(hist[i, -1] - now)) <= focus_radius:
                focus.append(hist[i, -1][None])
        first = first and not drawn
    if neighbour_futures is not None:
        nf = _np(neighbour_futures, "neighbour_futures", 3)
        shown = False
        for i in range(min(a, len(nf))):
            if i == target or not hmask[i, -1]:
                continue
            line = np.concatenate([hist[i, -1:], nf[i]], axis=0)
            ax.plot(line[:, 0], line[:, 1], color=_NEIGHBOURS, lw=0.8, ls=":", alpha=0.5, zorder=1,
                    label=None if shown else "neighbours (future)")
            shown = True

    # predicted modes, coloured by probability
    if modes is not None:
        import matplotlib as mpl

        m = _np(modes, "modes", 3)
        probs = (_np(mode_probs, "mode_probs", 1) if mode_probs is not None
                 else np.full(len(m), 1.0 / max(len(m), 1)))
        if len(probs) != len(m):
            raise InputError(f"mode_probs has {len(probs)} entries for {len(m)} modes")
        cmap = mpl.colormaps["plasma"]
        lo, hi = (float(probs.min()), float(probs.max())) if len(probs) else (0.0, 1.0)
        if hi - lo < 1e-3:  # (nearly) uniform: one colour, a 0..max scale
            lo = 0.0
        norm = mpl.colors.Normalize(vmin=lo, vmax=max(hi, lo + 1e-6))
        order = np.argsort(probs)  # most probable drawn last (on top)
        labelled = set(order[::-1][:5].tolist())
        for k in order:
            colour = cmap(0.9 * norm(probs[k]))
            line = np.concatenate([now[None], m[k]], axis=0)
            ax.plot(line[:, 0], line[:, 1], color=colour, lw=1.3, alpha=0.9, zorder=3)
            ax.scatter(m[k, -1, 0], m[k, -1, 1], color=colour, s=12, zorder=3)
            if k in labelled:
                ax.annotate(f"{float(probs[k]):.2f}", m[k, -1], textcoords="offset points", xytext=(4, 2),
                            fontsize=7, color=colour, zorder=6)
            if step is not None and 0 <= step < m.shape[1]:
                ax.scatter(m[k, step, 0], m[k, step, 1], marker="|", color=colour, s=30, zorder=3)
        if len(m):
            ax.plot([], [], color=cmap(0.6), lw=1.3, label=f"{len(m)} predicted modes (colour, label = probability)")
            sm = mpl.cm.ScalarMappable(norm=norm, cmap=mpl.colors.ListedColormap(cmap(np.linspace(0, 0.9, 256))))
            ax.figure.colorbar(sm, ax=ax, fraction=0.04, pad=0.02, label="mode probability")
        focus.append(m.reshape(-1, 2))

    # top-K predecessors at the chosen step
    for rank, (row, prob) in enumerate(predecessors or []):
        row = int(row)
        if not 0 <= row < a or not hmask[row].any():
            continue
        _track(ax, hist[row], hmask[row], color=_PREDECESSOR, lw=2.4, alpha=0.9, zorder=4,
               label=None if rank else f"top-{len(predecessors)} predecessors (PnS)")
        end = hist[row][hmask[row]][-1]
        ax.scatter(end[0], end[1], color=_PREDECESSOR, s=22, zorder=4)
        ax.annotate(f"#{row} p={float(prob):.2f}", end, textcoords="offset points", xytext=(6, 6 + 14 * rank),
                    fontsize=8, color=_PREDECESSOR, zorder=6,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": _PREDECESSOR, "alpha": 0.85})
        focus.append(end[None])
    if true_predecessor is not None and 0 <= int(true_predecessor) < a and hmask[int(true_predecessor)].any():
        end = hist[int(true_predecessor)][hmask[int(true_predecessor)]][-1]
        ax.scatter(end[0], end[1], s=160, facecolor="none", edgecolor=_TRUE_PRED, lw=1.6, zorder=5,
                   label="labelled predecessor (generated data)")
        focus.append(end[None])

    # the target: history solid, future dashed
    _track(ax, hist[target], hmask[target], color=_SUCCESSOR, lw=2.8, zorder=5, label="target (history)")
    ax.scatter(now[0], now[1], color=_SUCCESSOR, s=34, zorder=6, edgecolor="k", linewidths=0.5)
    if fut is not None and fmask.any():
        pts = np.concatenate([now[None], fut], axis=0)
        _track(ax, pts, np.r_[True, fmask], color=_SUCCESSOR, lw=1.8, ls="--", zorder=5, label="target (future)")
        last = fut[fmask][-1]
        ax.scatter(last[0], last[1], color=_SUCCESSOR, marker="x", s=40, zorder=6)
        if step is not None and 0 <= step < len(fut) and fmask[step]:
            ax.scatter(fut[step, 0], fut[step, 1], marker="D", s=36, facecolor="white", edgecolor=_SUCCESSOR,
                       lw=1.4, zorder=6, label=f"future step {step + 1} (predecessors' step)")
        focus.append(fut[fmask])

    # a square view around what matters (equal axes, metres)
    pts = np.concatenate([p.reshape(-1, 2) for p in focus if p.size], axis=0)
    pts = pts[np.isfinite(pts).all(1)]
    lo, hi = pts.min(0), pts.max(0)
    centre = 0.5 * (lo + hi)
    half = max(0.5 * float((hi - lo).max()) + 4.0, float(min_half_width))
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.25)
    if title:
        ax.set_title(title, fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=7, framealpha=0.85)
    return ax


def plot_sample(
    dataset: str | None = None,
    path: str | os.PathLike = "sample.png",
    *,
    split: str = "test",
    index: int = 0,
    checkpoint: str | os.PathLike | None = None,
    agent: int | None = None,
    step: int | None = None,
    spec=None,
    data_root: str | None = None,
    **spec_fields,
) -> SampleFigure:
    """Draw sample ``index`` of ``split`` to the PNG ``path`` (written atomically): what ``pns plot-sample`` does.

    Vehicle data (``VehicleBatch``) is drawn in the target frame (origin at the target's current
    position, its heading along ``+y``) with its lanes; scene data (``SceneBatch``: ETH/UCY, the
    generated world) in the dataset's own frame; both in metres with equal axes. Returns a
    :class:`~pns_plugin.apps.plot_sample.SampleFigure`.

    Args:
        dataset: a dataset name; with ``checkpoint`` and no ``dataset`` (nor ``spec``), the data
            spec is the checkpoint's.
        path: the PNG to write.
        split: ``train``, ``val`` or ``test``.
        index: sample (vehicle data) or scene (scene data) index in the split.
        checkpoint: a ``pns train`` checkpoint: its modes (coloured by probability) and, when PnS
            is attached, the top-K predecessors of future step ``step`` are drawn.
        agent: scene data: the row drawn as the target (default:
            :func:`~pns_plugin.apps.plot_sample.scene_target`).
        step: 0-based future step of the predecessors (default: the last).
        spec: a ready :class:`~pns_plugin.data.spec.DataSpec` (in place of ``dataset`` + fields).
        data_root: replaces the spec's data folder.
        **spec_fields: other ``DataSpec`` fields (``map``, ``rate_hz``, ``subset``, ``limit`` …).
    """
    from pns_plugin.apps.plot_sample import SampleFigure, lane_label, load_model, load_sample, predict, scene_target
    from pns_plugin.data.spec import DataSpec

    model = model_spec = None
    if checkpoint is not None:
        model, model_spec, ckpt_data = load_model(checkpoint)
        if spec is None and dataset is None:
            spec = ckpt_data
    if spec is None:
        if dataset is None:
            raise InputError("plot-sample needs --dataset (or a --checkpoint whose data spec is used)")
        spec = DataSpec(dataset, **{"batch_size": 1, **spec_fields})
    if data_root is not None:
        spec = dataclasses.replace(spec, data_root=data_root)
    spec = dataclasses.replace(spec, batch_size=1, num_workers=0)
    wants = {"gatraj": "scene", "laformer": "vehicle"}.get(model_spec.backbone) if model_spec else None
    if wants is not None and wants != spec.kind:
        data_kind = "pedestrian scene data (eth_ucy, world)" if wants == "scene" else \
            "target-centric vehicle data (argoverse1, argoverse2, av2_sensor, nuscenes_scenarionet, world_targets)"
        raise InputError(f"the checkpoint's {model_spec.label} runs on {data_kind}, not {spec.dataset}")
    batch, n = load_sample(spec, split, index)
    if step is not None and step < 0:
        raise InputError(f"--step must be >= 1, got {step + 1}")

    scene = spec.kind == "scene"
    if scene:
        target = scene_target(batch) if agent is None else int(agent)
        if not 0 <= target < batch.num_agents:
            raise InputError(f"--agent {target} is out of range: the scene has {batch.num_agents} agents, "
                             f"valid 0..{batch.num_agents - 1}")
        hist, hmask = batch.obs.numpy(), None
        fut_all = batch.future.numpy()
        fut, fmask, t_f = fut_all[target], None, batch.pred_len
        lanes = lane_mask = None
        sample_id = (batch.scene_ids or [f"scene {index}"])[0]
        frame = "dataset frame (world coordinates)"
        true_ids = batch.predecessor_ids[target].numpy() if batch.predecessor_ids is not None else None
    else:
        target = 0
        hist, hmask = batch.agents[0].numpy(), batch.agent_mask[0].numpy()
        fut, fmask, fut_all = batch.future[0].numpy(), batch.future_mask[0].numpy(), None
        t_f = fut.shape[0]
        lanes = None if batch.lanes is None else batch.lanes[0].numpy()
        lane_mask = None if batch.lane_mask is None else batch.lane_mask[0].numpy()
        sample_id = batch.sample_ids[0]
        frame = "target frame, +y = heading"
        true_ids = None
        if batch.predecessor_ids is not None:  # pool index b·A + row with b = 0
            true_ids = batch.predecessor_ids[0].numpy()
    t = (t_f - 1) if step is None else int(step)
    if not 0 <= t < t_f:
        raise InputError(f"--step {t + 1} is out of range: the future has {t_f} steps, valid 1..{t_f}")

    modes = probs = None
    preds: list[tuple[int, float]] = []
    model_line = ""
    if model is not None:
        pred = predict(model, batch, target, top_k=(model_spec.pns or {}).get("top_k"))
        modes, probs = pred["modes"], pred["probs"]
        model_line = f"{model_spec.label}: {len(modes)} modes"
        if pred["pred_rows"] is not None:
            preds = [(int(r), float(p)) for r, p in zip(pred["pred_rows"][t], pred["pred_probs"][t]) if r >= 0]
            model_line += f"; PnS top-{len(pred['pred_rows'][t])} predecessors at future step {t + 1}"
            if not preds:
                model_line += " (no candidate)"
    true_pred = None
    if true_ids is not None and int(true_ids[t]) >= 0:
        true_pred = int(true_ids[t])

    num_lanes = 0
    if lanes is not None and lane_mask is not None:
        num_lanes = int(lane_mask.any(-1).sum())
    neighbours = int((hmask.any(-1).sum() - 1) if hmask is not None else hist.shape[0] - 1)
    dt = getattr(batch, "dt", None)
    horizon = f"{hist.shape[1]} + {t_f} steps" + (f" at {1 / dt:g} Hz" if dt else "")
    map_part = ""
    if not scene:
        map_part = f", {num_lanes} {'road segments' if spec.map == 'osm_navmap' else 'lane segments'}" \
            if lanes is not None else ", no map"
    title = (f"{spec.dataset} {split} #{index}: {sample_id}\n"
             f"{frame}; metres; {horizon}; {neighbours} {'neighbour' if neighbours == 1 else 'neighbours'}{map_part}")
    if model_line:
        title += f"\n{model_line}"
    fig, ax = new_figure(size=(7.5, 7.5))
    plot_sample_panel(
        ax, hist, hmask, target=target, future=fut, future_mask=fmask, neighbour_futures=fut_all,
        lanes=lanes, lane_mask=lane_mask, lane_label=lane_label(spec), modes=modes, mode_probs=probs,
        predecessors=preds, step=t if (preds or modes is not None or true_pred is not None) else None,
        true_predecessor=true_pred, title=title, min_half_width=8.0 if scene else 25.0,
    )
    out = save_figure(fig, path)
    return SampleFigure(
        path=out, dataset=spec.dataset, split=split, index=int(index), sample_id=str(sample_id), num_samples=n,
        kind=spec.kind, target=target, frame=frame, num_lanes=num_lanes,
        model=None if model_spec is None else model_spec.label,
        mode_probs=[] if probs is None else [float(p) for p in probs], predecessors=preds, step=t,
    )
