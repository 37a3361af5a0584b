"""Sanity measures of a world (plain numpy on any [N, T, 2] positions): constant velocity, follow-the-predecessor."""

from __future__ import annotations

import numpy as np

from pns_plugin.data.world.scene import World

__all__ = ["constant_velocity", "follow_predecessors", "final_displacement", "world_sanity"]

# ----------------------------------------------------------------------------------------------
# sanity measures (plain numpy, usable on any [N, T, 2] positions)


def _velocity(obs: np.ndarray, vel_steps: int) -> np.ndarray:
    k = max(1, min(int(vel_steps), obs.shape[1] - 1))
    return (obs[:, -1] - obs[:, -1 - k]) / k  # displacement per step


def constant_velocity(obs: np.ndarray, pred_len: int, vel_steps: int = 3) -> np.ndarray:
    """``[N, pred_len, 2]`` constant-velocity extrapolation of ``obs [N, T_h, 2]``.

    The velocity is the mean displacement over the last ``vel_steps`` observed steps (less noisy
    than the last step alone; the same estimate is used by :func:`follow_predecessors`).
    """
    obs = np.asarray(obs, dtype=np.float64)
    v = _velocity(obs, vel_steps)
    k = np.arange(1, pred_len + 1, dtype=np.float64)
    return obs[:, -1][:, None] + k[None, :, None] * v[:, None]


def _extended_traces(obs: np.ndarray, vel_steps: int, reach: float = 50.0):
    """Observed traces extended straight backwards / forwards: points ``[N, T_h + 2, 2]`` and
    per-segment speeds (metres per step) ``[N, T_h + 1]``."""
    k = max(1, min(int(vel_steps), obs.shape[1] - 1))
    v_first = (obs[:, k] - obs[:, 0]) / k
    v_last = (obs[:, -1] - obs[:, -1 - k]) / k
    sp_first = np.linalg.norm(v_first, axis=-1)
    sp_last = np.linalg.norm(v_last, axis=-1)
    u_first = v_first / np.maximum(sp_first, 1e-9)[:, None]
    u_last = v_last / np.maximum(sp_last, 1e-9)[:, None]
    pts = np.concatenate(
        [(obs[:, 0] - reach * u_first)[:, None], obs, (obs[:, -1] + reach * u_last)[:, None]], axis=1
    )
    seg = np.linalg.norm(np.diff(obs, axis=1), axis=-1)
    speeds = np.concatenate([sp_first[:, None], seg, sp_last[:, None]], axis=1)
    return pts, speeds


def _project(x: np.ndarray, pts: np.ndarray):
    """Nearest segment of polylines ``pts [N, P, 2]`` to points ``x [N, 2]``: index ``[N]`` and unit
    direction ``[N, 2]``."""
    a, b = pts[:, :-1], pts[:, 1:]
    ab = b - a
    len2 = np.maximum((ab**2).sum(-1), 1e-12)
    t = np.clip(((x[:, None] - a) * ab).sum(-1) / len2, 0.0, 1.0)
    d2 = ((a + t[..., None] * ab - x[:, None]) ** 2).sum(-1)
    j = np.argmin(d2, axis=1)
    rows = np.arange(x.shape[0])
    direction = ab[rows, j] / np.sqrt(len2[rows, j])[:, None]
    return j, direction


def follow_predecessors(
    positions: np.ndarray,
    predecessor_ids: np.ndarray,
    obs_len: int,
    vel_steps: int = 3,
    substeps: int = 4,
) -> np.ndarray:
    """Oracle "follow the predecessor's observed trace" prediction ``[N, T_f, 2]``.

    The successor starts at its last observed position with its own (constant-velocity) speed and
    moves, at every future step ``k``, along the observed trace of ``predecessor_ids[:, k]``
    (extended straight beyond its end): it takes the direction of the trace's segment nearest to
    where it is, so it keeps its lateral offset from the trace (while the nearest point lies before
    the trace's first position it keeps its own heading), and scales its speed by the
    predecessor's speed on that segment relative to the predecessor's speed where the successor
    started (so a predecessor that slowed down after a turn makes the successor slow down there
    too). Steps with no predecessor (``-1``) continue straight: with no ids at all this is exactly
    :func:`constant_velocity`. Only observed positions of the predecessors are used.

    Args:
        positions: ``[N, T, 2]`` (only ``[:, :obs_len]`` is read).
        predecessor_ids: ``[N, T_f]`` global agent indices or ``-1``.
        obs_len: observed steps.
    """
    positions = np.asarray(positions, dtype=np.float64)
    ids = np.asarray(predecessor_ids, dtype=np.int64)
    obs = positions[:, :obs_len]
    n, t_f = ids.shape
    v = _velocity(obs, vel_steps)
    speed = np.linalg.norm(v, axis=-1)
    heading = v / np.maximum(speed, 1e-9)[:, None]
    pts, seg_speed = _extended_traces(obs, vel_steps)
    x = obs[:, -1].copy()
    out = np.empty((n, t_f, 2))
    rows = np.arange(n)
    # reference speed of each step's predecessor where the successor started
    ref = np.ones((n, t_f))
    for k in range(t_f):
        p = np.maximum(ids[:, k], 0)
        j, _ = _project(obs[:, -1], pts[p])
        ref[:, k] = np.maximum(seg_speed[p, j], 1e-6)
    h = 1.0 / substeps
    for k in range(t_f):
        has = ids[:, k] >= 0
        p = np.maximum(ids[:, k], 0)
        for _ in range(substeps):
            j, direction = _project(x, pts[p])
            ratio = seg_speed[p, j] / ref[:, k]
            # behind the start of the trace: keep walking straight until it is reached
            follow = has & (j > 0)
            step_dir = np.where(follow[:, None], direction, heading)
            step = np.where(has, speed * ratio, speed)
            x = x + h * step[:, None] * step_dir
            heading = step_dir
        out[rows, k] = x
    return out


def final_displacement(pred: np.ndarray, future: np.ndarray) -> np.ndarray:
    """``[N]`` L2 distance between the last predicted and the last true position."""
    return np.linalg.norm(np.asarray(pred)[:, -1] - np.asarray(future)[:, -1], axis=-1)


def world_sanity(world: World, vel_steps: int = 3) -> dict[str, float]:
    """How much the predecessors' traces tell about the future of a world.

    Returns mean FDEs (metres) of :func:`constant_velocity` (``cv_*``) and of the
    :func:`follow_predecessors` oracle (``oracle_*``) over the agents that turn during their
    future (``turn_in_future``) in scenes with predecessors (``*_with``) and without
    (``*_without``), over all agents (``*_all``), the relative gains ``gain_with`` /
    ``gain_without`` (``1 - oracle / cv``), the spread of the turning agents' futures: std (degrees)
    of the angle of their final displacement relative to the straight extrapolation
    (``angle_std_turning``; ``angle_std_corridor`` over every corridor walker) and the RMS distance
    of their final positions from the constant-velocity end point (``cv_rms_turning``), and the
    fraction of future steps with a predecessor (``label_coverage``).
    """
    pos = world.positions.astype(np.float64)
    obs, fut = pos[:, : world.obs_len], pos[:, world.obs_len :]
    cv = constant_velocity(obs, world.pred_len, vel_steps)
    oracle = follow_predecessors(pos, world.predecessor_ids, world.obs_len, vel_steps)
    e_cv, e_or = final_displacement(cv, fut), final_displacement(oracle, fut)
    scene_pred = world.has_predecessor[world.scene_index]
    turning = world.turn_in_future
    with_, without = turning & scene_pred, turning & ~scene_pred

    def mean(values, mask):
        return float(values[mask].mean()) if mask.any() else float("nan")

    v = cv[:, -1] - obs[:, -1]
    d = fut[:, -1] - obs[:, -1]
    ang = np.degrees(np.arctan2(v[:, 0] * d[:, 1] - v[:, 1] * d[:, 0], (v * d).sum(-1)))
    corridor = world.corridor >= 0
    out = {
        "cv_with": mean(e_cv, with_),
        "oracle_with": mean(e_or, with_),
        "cv_without": mean(e_cv, without),
        "oracle_without": mean(e_or, without),
        "cv_all": float(e_cv.mean()),
        "oracle_all": float(e_or.mean()),
        "angle_std_turning": float(np.std(ang[turning])) if turning.any() else float("nan"),
        "angle_std_corridor": float(np.std(ang[corridor])) if corridor.any() else float("nan"),
        "cv_rms_turning": float(np.sqrt((e_cv[turning] ** 2).mean())) if turning.any() else float("nan"),
        "label_coverage": float((world.predecessor_ids >= 0).mean()),
        "num_turning_with": int(with_.sum()),
        "num_turning_without": int(without.sum()),
    }
    out["gain_with"] = 1.0 - out["oracle_with"] / out["cv_with"]
    out["gain_without"] = 1.0 - out["oracle_without"] / out["cv_without"]
    return out


