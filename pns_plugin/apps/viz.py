"""Matplotlib figures for scenes, predecessor probabilities and training curves.

matplotlib is imported lazily inside the functions (importing this module has no side effects);
when no display is available the non-interactive ``Agg`` backend is selected. Every function takes
plain numpy arrays or torch tensors.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pns_plugin.core.errors import InputError

__all__ = [
    "plot_scene",
    "plot_predecessor_heatmap",
    "plot_training_curves",
    "save_figure",
    "new_figure",
    "plot_world_scene",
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
