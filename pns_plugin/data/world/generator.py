"""The seeded generator of the predecessor world (corridors, streams, key successors and predecessors)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.world.config import WorldConfig
from pns_plugin.data.world.scene import ROLE_KEY_PREDECESSOR, ROLE_KEY_SUCCESSOR, ROLE_STREAM, World

__all__ = ["generate_world", "make_world_splits"]

_SPLIT_SEED_OFFSETS = {"train": 0, "val": 1_000_003, "test": 2_000_006}



# ----------------------------------------------------------------------------------------------
# generation


def _counts(rng: np.random.Generator, bounds: tuple[int, int], size: int) -> np.ndarray:
    return rng.integers(int(bounds[0]), int(bounds[1]) + 1, size=size)


def _unit(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def _normal(theta: np.ndarray) -> np.ndarray:
    return np.stack([-np.sin(theta), np.cos(theta)], axis=-1)


def _corridor_xy(s, start, theta0, delta, radius, offset):
    """Position on a corridor (straight, fillet of ``radius`` turning by ``delta``, straight).

    ``s``: ``[A, T]`` arc relative to the start of the turn; the other inputs ``[A]`` (``start``
    ``[A, 2]``). ``offset`` is the lateral (left-positive) offset from the centre line.
    """
    sign = np.where(delta >= 0, 1.0, -1.0)[:, None]
    length = (radius * np.abs(delta))[:, None]
    theta0_ = theta0[:, None]
    frac = np.clip(s / np.maximum(length, 1e-9), 0.0, 1.0)
    heading = theta0_ + delta[:, None] * frac
    centre = start + sign * radius[:, None] * _normal(theta0)  # [A, 2]
    on_arc = centre[:, None] - (sign * radius[:, None])[..., None] * _normal(heading)
    end = centre - (sign * radius[:, None]) * _normal(theta0 + delta)
    before = start[:, None] + np.minimum(s, 0.0)[..., None] * _unit(theta0_)
    after = end[:, None] + np.maximum(s - length, 0.0)[..., None] * _unit(theta0_ + delta[:, None])
    xy = np.where((s <= 0)[..., None], before, np.where((s >= length)[..., None], after, on_arc))
    return xy + offset[:, None, None] * _normal(heading), heading


def _integrate_arc(s0, v_pre, v_post, length, steps, dt, substeps=8):
    """Arc positions ``[A, steps]`` from ``s0`` with speed ``v_pre`` before the turn, ``v_post`` after
    it and a linear blend (in arc) along the fillet ``[0, length]``."""
    out = np.empty((s0.shape[0], steps))
    s = s0.astype(np.float64).copy()
    out[:, 0] = s
    h = dt / substeps
    length = np.maximum(length, 1e-9)
    for t in range(1, steps):
        for _ in range(substeps):
            # midpoint rule: exact on the straight parts, second order on the blend
            v1 = v_pre + (v_post - v_pre) * np.clip(s / length, 0.0, 1.0)
            mid = s + 0.5 * h * v1
            v2 = v_pre + (v_post - v_pre) * np.clip(mid / length, 0.0, 1.0)
            s = s + h * v2
        out[:, t] = s
    return out


def _stream_labels(arc, obs_len, branch, valid):
    """Per-step predecessor (slot index within the corridor) for padded corridor agents.

    Candidates of walker ``i``: valid walkers of the same branch strictly ahead of it at the last
    observed step. At future step ``k`` the label is the candidate whose observed arc interval
    ``[arc(0), arc(obs_len - 1)]`` is closest to ``i``'s arc at that step (ties: the nearest one
    ahead). ``arc``: ``[C, A, T]``; ``branch``/``valid``: ``[C, A]``. Returns ``[C, A, T_f]`` slot
    indices or ``-1`` (no candidate).
    """
    now = arc[:, :, obs_len - 1]  # [C, A]
    first = arc[:, :, 0]
    fut = arc[:, :, obs_len:]  # [C, A, T_f]
    # candidate p for successor i: same branch, valid, strictly ahead now
    cand = (
        valid[:, :, None]
        & valid[:, None, :]
        & (branch[:, :, None] == branch[:, None, :])
        & (now[:, None, :] > now[:, :, None])
    )  # [C, i, p]
    s = fut[:, :, None, :]  # [C, i, 1, T_f]
    lo = first[:, None, :, None]
    hi = now[:, None, :, None]
    gap = np.maximum(np.maximum(lo - s, s - hi), 0.0)  # [C, i, p, T_f]
    lead = (now[:, None, :] - now[:, :, None])[..., None]  # tie-break: nearest ahead
    score = np.where(cand[..., None], gap * 1e3 + lead, np.inf)
    best = np.argmin(score, axis=2)  # [C, i, T_f]
    has = np.isfinite(np.take_along_axis(score, best[:, :, None, :], axis=2)[:, :, 0, :])
    return np.where(has, best, -1)


def generate_world(config: WorldConfig | None = None, **overrides: Any) -> World:
    """Generate ``config.num_scenes`` scenes (see the module docstring). Deterministic in ``config``."""
    cfg = config if config is not None else WorldConfig()
    if overrides:
        cfg = replace(cfg, **overrides)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x9E3779B9]))
    W, T, To, dt = cfg.num_scenes, cfg.seq_len, cfg.obs_len, cfg.dt
    rad = math.pi / 180.0

    # ---- scenes and corridors --------------------------------------------------------------
    has_pred = rng.random(W) >= cfg.no_predecessor_prob
    n_corr = _counts(rng, cfg.corridors_per_scene, W)
    C = int(n_corr.sum())
    c_scene = np.repeat(np.arange(W), n_corr)
    c_pred = has_pred[c_scene]
    start = rng.uniform(0.25, 0.75, size=(C, 2)) * cfg.scene_size  # start of the turn
    h_lo, h_hi = cfg.heading_range
    # the full circle draws exactly as before heading_range existed (180 * π/180 is not exactly π)
    theta0 = rng.uniform(-math.pi, math.pi, size=C) if (h_lo, h_hi) == (-180.0, 180.0) else (
        rng.uniform(h_lo * rad, h_hi * rad, size=C))
    radius = rng.uniform(*cfg.turn_radius, size=C)
    a_lo, a_hi = cfg.bend_angle
    delta0 = rng.uniform(a_lo, a_hi, size=C) * rng.choice([-1.0, 1.0], size=C)
    fork = rng.random(C) < cfg.fork_prob
    # second branch: uniform over [-a_hi, a_hi] minus a band of ±separation around the first branch
    sep = cfg.fork_min_separation
    width = 2 * a_hi
    band_lo = np.maximum(delta0 - sep, -a_hi)
    band_hi = np.minimum(delta0 + sep, a_hi)
    free = width - (band_hi - band_lo)
    u = rng.uniform(0.0, 1.0, size=C) * free
    delta1 = np.where(u < band_lo + a_hi, -a_hi + u, band_hi + (u - (band_lo + a_hi)))
    delta = np.stack([delta0, np.where(fork, delta1, delta0)], axis=1) * rad  # [C, 2]
    factor = rng.uniform(*cfg.branch_speed_factor, size=(C, 2))
    base_speed = rng.uniform(*cfg.speed_range, size=C)
    lat_std = rng.uniform(*cfg.lateral_offset_std, size=W)[c_scene]

    # ---- walkers (padded per corridor: slot 0 key successor, slot 1 key predecessor) ---------
    A = int(cfg.agents_per_corridor[1])
    n_walk = _counts(rng, cfg.agents_per_corridor, C)
    slot = np.arange(A)[None, :]
    valid = slot < n_walk[:, None]
    valid[:, 1] &= c_pred  # no key predecessor without predecessors (slot stays empty)
    role = np.full((C, A), ROLE_STREAM, dtype=np.int8)
    role[:, 0] = ROLE_KEY_SUCCESSOR
    role[:, 1] = np.where(c_pred, ROLE_KEY_PREDECESSOR, ROLE_STREAM)
    branch = np.where(fork[:, None], rng.integers(0, 2, size=(C, A)), 0).astype(np.int8)
    branch[:, 1] = branch[:, 0]  # the key predecessor walks the key successor's branch

    speed = base_speed[:, None] * (1.0 + cfg.speed_jitter * rng.standard_normal((C, A)))
    speed = np.clip(speed, *cfg.speed_limits)
    f_walk = np.take_along_axis(factor, branch.astype(np.int64), axis=1)
    f_walk = f_walk * (1.0 + 0.5 * cfg.speed_jitter * rng.standard_normal((C, A)))
    v_post = np.clip(speed * f_walk, *cfg.speed_limits)
    d_walk = np.take_along_axis(delta, branch.astype(np.int64), axis=1)  # [C, A]
    length = radius[:, None] * np.abs(d_walk)
    offset = np.clip(
        lat_std[:, None] * rng.standard_normal((C, A)), -0.75 * radius[:, None], 0.75 * radius[:, None]
    )

    obs_time = (To - 1) * dt
    s_succ0 = -rng.uniform(*cfg.bend_ahead, size=C) - obs_time * speed[:, 0]  # s(0) of key successor
    s_pred0 = rng.uniform(*cfg.predecessor_start, size=C)
    # further walkers: group 0 behind the key successor, 1 between, 2 ahead of the key predecessor
    mix = np.asarray(cfg.stream_mix, dtype=np.float64)
    mix = mix / mix.sum()
    group = rng.choice(3, size=(C, A), p=mix)
    group = np.where(c_pred[:, None], group, 0)
    gap_min, gap_mean = cfg.headway
    gaps = gap_min + rng.exponential(gap_mean, size=(C, A)) if gap_mean > 0 else np.full((C, A), gap_min)
    others = slot >= 2
    s0 = np.zeros((C, A))
    s0[:, 0] = s_succ0
    s0[:, 1] = s_pred0
    behind = others & (group == 0)
    ahead = others & (group == 2)
    between = others & (group == 1)
    s0 = np.where(behind, s_succ0[:, None] - np.cumsum(np.where(behind, gaps, 0.0), axis=1), s0)
    s0 = np.where(ahead, s_pred0[:, None] + np.cumsum(np.where(ahead, gaps, 0.0), axis=1), s0)
    room = s_pred0 - s_succ0  # > 0 always
    s0 = np.where(between, s_succ0[:, None] + rng.uniform(0.15, 0.85, size=(C, A)) * room[:, None], s0)

    arc = _integrate_arc(
        s0.reshape(-1), speed.reshape(-1), v_post.reshape(-1), length.reshape(-1), T, dt
    ).reshape(C, A, T)

    def rep(x):  # per corridor -> per padded walker
        return np.broadcast_to(x[:, None], (C, A) + x.shape[1:]).reshape((C * A,) + x.shape[1:])

    xy, heading = _corridor_xy(
        arc.reshape(C * A, T), rep(start), rep(theta0), d_walk.reshape(-1), rep(radius), offset.reshape(-1)
    )
    xy = xy.reshape(C, A, T, 2)
    labels = _stream_labels(arc, To, branch, valid)  # slots
    turn = heading.reshape(C, A, T)
    turned = np.abs(turn[:, :, -1] - turn[:, :, To - 1])
    turn_in_future = (arc[:, :, To - 1] <= 0) & (turned >= 15 * rad)

    # ---- distractors ------------------------------------------------------------------------
    n_dis = _counts(rng, cfg.distractors, W)
    D = int(n_dis.sum())
    d_scene = np.repeat(np.arange(W), n_dis)
    d_now = rng.uniform(0.0, cfg.scene_size, size=(D, 2))
    d_dir = _unit(rng.uniform(-math.pi, math.pi, size=D))
    d_speed = np.clip(
        rng.uniform(*cfg.speed_range, size=D) * (1 + cfg.speed_jitter * rng.standard_normal(D)),
        *cfg.speed_limits,
    )
    steps = (np.arange(T) - (To - 1)) * dt
    d_xy = d_now[:, None] + (d_speed[:, None] * steps[None])[..., None] * d_dir[:, None]

    # ---- flatten, shuffle within scenes, re-index labels ----------------------------------------
    flat_valid = valid.reshape(-1)
    cw_scene = np.repeat(c_scene, A)[flat_valid]
    all_scene = np.concatenate([cw_scene, d_scene])
    all_xy = np.concatenate([xy.reshape(C * A, T, 2)[flat_valid], d_xy], axis=0)
    n_cw = cw_scene.shape[0]
    order = np.lexsort((rng.random(all_scene.shape[0]), all_scene))  # stable scene order, shuffled inside
    new_index = np.empty_like(order)
    new_index[order] = np.arange(order.shape[0])
    # corridor labels: slot -> padded flat -> compact corridor-walker index -> global index
    padded_to_compact = np.full(C * A, -1, dtype=np.int64)
    padded_to_compact[flat_valid] = np.arange(n_cw)
    lab = labels.reshape(C * A, -1)[flat_valid]  # slot ids
    corr_of = np.repeat(np.arange(C), A)[flat_valid]
    padded = np.where(lab >= 0, corr_of[:, None] * A + lab, 0)
    glob = np.where(lab >= 0, new_index[padded_to_compact[padded]], -1)
    pred_ids = np.concatenate([glob, np.full((D, cfg.pred_len), -1, dtype=np.int64)], axis=0)
    pred_ids = np.where(pred_ids >= 0, pred_ids, -1)[order]

    noise = cfg.position_noise * rng.standard_normal(all_xy.shape)
    positions = (all_xy + noise)[order].astype(np.float32)
    counts = np.bincount(all_scene, minlength=W)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    nan_d = np.full(D, np.nan)
    n_all = positions.shape[0]
    name = f"world-s{cfg.seed}"
    return World(
        positions=positions,
        offsets=offsets,
        window_frames=np.arange(W, dtype=np.int64),
        source=np.zeros(W, dtype=np.int64),
        agent_ids=np.arange(n_all, dtype=np.int64),
        files=[name],
        obs_len=To,
        pred_len=cfg.pred_len,
        skips=[1],
        file_names=[name],
        predecessor_ids=pred_ids.astype(np.int64),
        role=np.concatenate([role.reshape(-1)[flat_valid], np.zeros(D, np.int8)])[order],
        corridor=np.concatenate([corr_of, np.full(D, -1)])[order],
        branch=np.concatenate([branch.reshape(-1)[flat_valid], np.full(D, -1, np.int8)])[order],
        arc=np.concatenate([arc.reshape(C * A, T)[flat_valid], np.full((D, T), np.nan)])[order],
        turn_in_future=np.concatenate([turn_in_future.reshape(-1)[flat_valid], np.zeros(D, bool)])[order],
        bend_angle=np.concatenate([d_walk.reshape(-1)[flat_valid], nan_d])[order] / rad,
        has_predecessor=has_pred,
        dt=dt,
        config=cfg,
    )


def make_world_splits(
    config: WorldConfig | None = None, sizes: dict[str, int] | None = None
) -> dict[str, World]:
    """Train / val / test worlds from disjoint seeds (``seed``, ``seed + 1000003``, ``seed + 2000006``).

    ``sizes`` overrides ``num_scenes`` per split; default: train ``num_scenes``, val and test a
    fifth of it (at least 1).
    """
    cfg = config if config is not None else WorldConfig()
    if sizes is None:
        small = max(1, cfg.num_scenes // 5)
        sizes = {"train": cfg.num_scenes, "val": small, "test": small}
    unknown = sorted(set(sizes) - set(_SPLIT_SEED_OFFSETS))
    if unknown:
        raise InputError(
            f"make_world_splits: unknown split(s) {unknown}; valid: {sorted(_SPLIT_SEED_OFFSETS)}"
        )
    return {
        name: generate_world(replace(cfg, num_scenes=int(n), seed=cfg.seed + _SPLIT_SEED_OFFSETS[name]))
        for name, n in sizes.items()
    }




