"""A seeded "predecessor world": ETH/UCY-shaped scenes whose futures are only visible in others' pasts.

Every scene holds 1–3 hidden *corridors*. A corridor is a straight path that, at a random place,
turns by a random continuous angle (a circular fillet of random radius) or forks into two branches
that turn by different angles, and whose walkers change speed after the turn by a per-branch
factor. Pedestrians walk each corridor in a stream; background *distractors* walk straight lines
in random directions. Each corridor has a *key successor*: an agent that, at the end of its
observation, has not reached the turn yet (its 8 observed steps are straight and say nothing about
where, by how much or whether it will turn) but reaches it during its 12 future steps. In most
scenes a *key predecessor* walked the same branch a few seconds earlier and turned inside its own
observed window, so the successor's route is written in that predecessor's observed trace. A
fraction ``no_predecessor_prob`` of scenes has nobody past the turn: there, the future is genuinely
unpredictable.

Ground truth for predecessor tracing is the arc-length bookkeeping of the generator: for agent
``i`` and future step ``k``, ``predecessor_ids[i, k]`` is the agent on the same corridor branch,
ahead of ``i`` at the end of the observation, whose *observed* stretch of the corridor lies closest
(in arc length) to where ``i`` is at step ``k`` (ties: the nearest one ahead); ``-1`` when nobody
is ahead of ``i`` on its branch (distractors, corridor leaders).

The arrays are laid out like :class:`pns_plugin.data.windows.WindowSet` (agents of all scenes
concatenated, ``offsets`` delimit scenes), so a world goes through the same dataset / collate path
as ETH/UCY windows. :func:`constant_velocity`, :func:`follow_predecessors` and
:func:`world_sanity` measure how much the predecessors' traces tell about the future.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from functools import partial
from typing import Any, NamedTuple

import numpy as np
import torch

from .eth_ucy import SceneDataset, collate_scenes
from .types import SceneBatch
from .windows import WindowSet

__all__ = [
    "WorldConfig",
    "World",
    "WorldItem",
    "WorldDataset",
    "collate_world",
    "generate_world",
    "make_world_splits",
    "constant_velocity",
    "follow_predecessors",
    "final_displacement",
    "world_sanity",
    "ROLE_DISTRACTOR",
    "ROLE_KEY_SUCCESSOR",
    "ROLE_KEY_PREDECESSOR",
    "ROLE_STREAM",
]

#: ``World.role`` codes.
ROLE_DISTRACTOR = 0
ROLE_KEY_SUCCESSOR = 1
ROLE_KEY_PREDECESSOR = 2
ROLE_STREAM = 3

_SPLIT_SEED_OFFSETS = {"train": 0, "val": 1_000_003, "test": 2_000_006}


def _pair(value, name: str, low: float | None = None) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"WorldConfig.{name} must be a (low, high) pair, got {value!r}") from None
    if a > b:
        raise ValueError(f"WorldConfig.{name} must have low <= high, got {value!r}")
    if low is not None and a < low:
        raise ValueError(f"WorldConfig.{name} must be >= {low}, got {value!r}")
    return (a, b)


@dataclass(frozen=True)
class WorldConfig:
    """Settings of :func:`generate_world`. Lengths in metres, speeds in m/s, angles in degrees.

    Args:
        num_scenes: number of scenes (observation windows).
        obs_len / pred_len / dt: observed steps, predicted steps and seconds between steps
            (ETH/UCY: 8, 12, 0.4).
        corridors_per_scene: inclusive range of hidden corridors per scene.
        agents_per_corridor: inclusive range of walkers per corridor (key successor and key
            predecessor included).
        bend_angle: range of ``|turn angle|``; the sign is random. A fork's second branch turns by
            any angle in ``[-bend_angle[1], bend_angle[1]]`` (straight on included) at least
            ``fork_min_separation`` away from the first branch.
        turn_radius: range of the radius of the circular fillet of a turn.
        fork_prob: probability that a corridor forks into two branches at its turn.
        fork_min_separation: minimum angle between the two branches of a fork.
        speed_range: range of a corridor's base walking speed before the turn.
        speed_jitter: relative std of each walker's speed around the corridor's base speed.
        branch_speed_factor: range of the factor by which walkers on a branch change speed after
            the turn (applied progressively along the fillet), with ``speed_jitter / 2`` per walker.
        speed_limits: walkers' speeds are clipped to this range.
        lateral_offset_std: range of a scene's std of walkers' lateral offsets from the centre line.
        position_noise: std of the i.i.d. per-step position jitter (annotation noise).
        bend_ahead: range of the arc distance from the key successor's last observed position to the
            start of the turn (inside the reach of its 12 future steps).
        predecessor_start: range of the key predecessor's first observed arc position relative to
            the start of the turn (so it turns during its observed window).
        headway: ``(min_gap, mean_extra_gap)``: gaps between consecutive walkers are
            ``min_gap + Exponential(mean_extra_gap)`` (Poisson-like arrivals).
        stream_mix: probabilities that a further walker of a corridor with a predecessor walks
            behind the key successor, between the key successor and the key predecessor, or ahead of
            the key predecessor. In scenes without predecessors every further walker is behind.
        distractors: inclusive range of straight-walking background agents per scene.
        scene_size: side of the square area (origin at its corner) in which turns and distractors lie.
        heading_range: range of a corridor's heading before its turn (``(-180, 180)``: any direction;
            a narrow range lays the corridors out roughly along ``+x``, which a model learns faster).
        no_predecessor_prob: probability that a scene has nobody past any of its turns.
        seed: seed of the generator; same config → bit-identical arrays.
    """

    num_scenes: int = 1000
    obs_len: int = 8
    pred_len: int = 12
    dt: float = 0.4
    corridors_per_scene: tuple[int, int] = (1, 3)
    agents_per_corridor: tuple[int, int] = (3, 7)
    bend_angle: tuple[float, float] = (30.0, 100.0)
    turn_radius: tuple[float, float] = (0.6, 2.0)
    fork_prob: float = 0.3
    fork_min_separation: float = 45.0
    speed_range: tuple[float, float] = (1.0, 1.6)
    speed_jitter: float = 0.08
    branch_speed_factor: tuple[float, float] = (0.65, 1.35)
    speed_limits: tuple[float, float] = (0.5, 2.2)
    lateral_offset_std: tuple[float, float] = (0.1, 0.3)
    position_noise: float = 0.02
    bend_ahead: tuple[float, float] = (0.3, 5.0)
    predecessor_start: tuple[float, float] = (-1.2, 0.2)
    headway: tuple[float, float] = (0.8, 1.6)
    stream_mix: tuple[float, float, float] = (0.55, 0.15, 0.3)
    distractors: tuple[int, int] = (0, 3)
    scene_size: float = 30.0
    heading_range: tuple[float, float] = (-180.0, 180.0)
    no_predecessor_prob: float = 0.15
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_scenes < 1:
            raise ValueError(f"WorldConfig.num_scenes must be >= 1, got {self.num_scenes!r}")
        if self.obs_len < 2 or self.pred_len < 1:
            raise ValueError(
                f"WorldConfig needs obs_len >= 2 and pred_len >= 1, got {self.obs_len!r}, {self.pred_len!r}"
            )
        if self.dt <= 0:
            raise ValueError(f"WorldConfig.dt must be > 0, got {self.dt!r}")
        lo, hi = _pair(self.corridors_per_scene, "corridors_per_scene", 1)
        _pair(self.agents_per_corridor, "agents_per_corridor", 1)
        a_lo, a_hi = _pair(self.bend_angle, "bend_angle", 0.0)
        if a_hi > 180:
            raise ValueError(f"WorldConfig.bend_angle must be <= 180 degrees, got {self.bend_angle!r}")
        _pair(self.turn_radius, "turn_radius", 1e-3)
        _pair(self.speed_range, "speed_range", 1e-3)
        _pair(self.branch_speed_factor, "branch_speed_factor", 1e-3)
        _pair(self.speed_limits, "speed_limits", 1e-3)
        _pair(self.lateral_offset_std, "lateral_offset_std", 0.0)
        _pair(self.bend_ahead, "bend_ahead", 0.0)
        _pair(self.predecessor_start, "predecessor_start")
        _pair(self.headway, "headway", 0.0)
        _pair(self.distractors, "distractors", 0)
        h_lo, h_hi = _pair(self.heading_range, "heading_range")
        if h_lo < -180 or h_hi > 180:
            raise ValueError(f"WorldConfig.heading_range must lie in [-180, 180] degrees, got {self.heading_range!r}")
        if not 0 <= self.fork_prob <= 1 or not 0 <= self.no_predecessor_prob <= 1:
            raise ValueError("WorldConfig.fork_prob and no_predecessor_prob must lie in [0, 1]")
        if not 0 <= self.fork_min_separation <= a_hi + a_lo:
            raise ValueError(
                f"WorldConfig.fork_min_separation must lie in [0, {a_hi + a_lo}] for bend_angle "
                f"{self.bend_angle!r}, got {self.fork_min_separation!r}"
            )
        if len(self.stream_mix) != 3 or min(self.stream_mix) < 0 or sum(self.stream_mix) <= 0:
            raise ValueError(
                f"WorldConfig.stream_mix must be 3 non-negative weights, got {self.stream_mix!r}"
            )
        if self.scene_size <= 0 or self.position_noise < 0 or self.speed_jitter < 0:
            raise ValueError("WorldConfig.scene_size must be > 0; position_noise, speed_jitter >= 0")
        del lo, hi

    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> WorldConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise TypeError(f"unknown WorldConfig field(s) {unknown}; valid fields: {sorted(known)}")
        tuples = {k: tuple(v) for k, v in values.items() if isinstance(v, list)}
        return cls(**{**values, **tuples})


_EXTRA_AGENT_FIELDS = ("predecessor_ids", "role", "corridor", "branch", "arc", "turn_in_future", "bend_angle")


@dataclass(eq=False)
class World(WindowSet):
    """A generated world: a :class:`~pns_plugin.data.windows.WindowSet` (one window = one scene)
    plus the generator's ground truth. Works wherever a ``WindowSet`` does (``SceneDataset``,
    ``select``, ...); :class:`WorldDataset` / :func:`collate_world` also carry ``predecessor_ids``.

    Window bookkeeping: ``window_frames[w] = w``, one pseudo file ``"world-s<seed>"`` (``source``
    all 0, ``skips == [1]``), ``agent_ids`` = agent index in the whole world, so
    ``scene_id(w) == "world-s<seed>:<w>"``.

    Extra attributes (agent axis ``N`` aligned with ``positions``):
        predecessor_ids: ``[N, pred_len]`` int64 global agent index (same scene, never itself) of the
            agent followed at each future step, ``-1`` for none.
        role: ``[N]`` int8, :data:`ROLE_DISTRACTOR`, :data:`ROLE_KEY_SUCCESSOR`,
            :data:`ROLE_KEY_PREDECESSOR` or :data:`ROLE_STREAM`.
        corridor: ``[N]`` int64 global corridor id, ``-1`` for distractors.
        branch: ``[N]`` int8 branch of the corridor (0 or 1), ``-1`` for distractors.
        arc: ``[N, T]`` float32 arc position along the corridor relative to the start of the turn
            (NaN for distractors).
        turn_in_future: ``[N]`` bool: the agent is before the turn at its last observed step and its
            heading along the corridor changes by at least 15° during the future.
        bend_angle: ``[N]`` float32 signed turn angle of the agent's branch, degrees (NaN for
            distractors).
        has_predecessor: ``[W]`` bool, the scene has walkers past its turns (``False`` for the
            ``no_predecessor_prob`` scenes).
        dt: seconds between steps.
        config: the :class:`WorldConfig` used (``None`` when unknown).
    """

    predecessor_ids: np.ndarray | None = None
    role: np.ndarray | None = None
    corridor: np.ndarray | None = None
    branch: np.ndarray | None = None
    arc: np.ndarray | None = None
    turn_in_future: np.ndarray | None = None
    bend_angle: np.ndarray | None = None
    has_predecessor: np.ndarray | None = None
    dt: float = 0.4
    config: WorldConfig | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.positions).shape[0]
        w = np.asarray(self.window_frames).shape[0]
        t = np.asarray(self.positions).shape[1] if np.asarray(self.positions).ndim == 3 else 0
        defaults = {
            "predecessor_ids": (np.full((n, self.pred_len), -1), np.int64),
            "role": (np.zeros(n), np.int8),
            "corridor": (np.full(n, -1), np.int64),
            "branch": (np.full(n, -1), np.int8),
            "arc": (np.full((n, t), np.nan), np.float32),
            "turn_in_future": (np.zeros(n), np.bool_),
            "bend_angle": (np.full(n, np.nan), np.float32),
            "has_predecessor": (np.zeros(w), np.bool_),
        }
        for name, (default, dtype) in defaults.items():
            value = getattr(self, name)
            setattr(self, name, np.ascontiguousarray(default if value is None else value, dtype=dtype))
        super().__post_init__()

    def validate(self) -> None:
        super().validate()
        n, w = self.num_agents, self.num_windows
        problems = []
        shapes = {
            "predecessor_ids": (n, self.pred_len),
            "role": (n,),
            "corridor": (n,),
            "branch": (n,),
            "arc": (n, self.seq_len),
            "turn_in_future": (n,),
            "bend_angle": (n,),
            "has_predecessor": (w,),
        }
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                problems.append(f"{name} has shape {getattr(self, name).shape}, expected {list(shape)}")
        if not problems and n:
            ids = self.predecessor_ids
            scene = self.scene_index
            ok = (ids == -1) | ((ids >= 0) & (ids < n))
            safe = np.where(ids >= 0, ids, 0)
            ok &= (ids == -1) | ((scene[safe] == scene[:, None]) & (safe != np.arange(n)[:, None]))
            if not ok.all():
                problems.append("predecessor_ids must be -1 or another agent of the same scene")
        if problems:
            raise ValueError("invalid World: " + "; ".join(problems))

    @property
    def num_scenes(self) -> int:
        return self.num_windows

    @property
    def scene_index(self) -> np.ndarray:
        """``[N]`` int64 scene of each agent."""
        return np.repeat(np.arange(self.num_windows, dtype=np.int64), np.diff(self.offsets))

    @property
    def scene_ids(self) -> list[str]:
        return [self.scene_id(i) for i in range(self.num_windows)]

    def local_predecessor_ids(self, index: int) -> np.ndarray:
        """``[n_i, pred_len]`` predecessor ids of scene ``index`` relative to the scene (``-1`` kept)."""
        index = range(self.num_windows)[index]
        a, b = int(self.offsets[index]), int(self.offsets[index + 1])
        ids = self.predecessor_ids[a:b]
        return np.where(ids >= 0, ids - a, -1)

    def select(self, indices: Sequence[int] | np.ndarray) -> World:
        """A new world holding scenes ``indices`` (in that order), predecessor ids re-based."""
        base = WindowSet.select(self, indices)
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        counts = self.agents_per_window[idx]
        rows = np.repeat(self.offsets[idx] - (np.cumsum(counts) - counts), counts) + np.arange(
            int(counts.sum())
        )
        # re-base per selected scene (a scene may be selected twice)
        shift = np.repeat(base.offsets[:-1] - self.offsets[idx], counts)
        ids = self.predecessor_ids[rows]
        ids = np.where(ids >= 0, ids + shift[:, None], -1)
        extras = {k: getattr(self, k)[rows] for k in _EXTRA_AGENT_FIELDS if k != "predecessor_ids"}
        return World(
            **{f.name: getattr(base, f.name) for f in fields(WindowSet)},
            predecessor_ids=ids,
            has_predecessor=self.has_predecessor[idx],
            dt=self.dt,
            config=self.config,
            **extras,
        )

    def scene(self, index: int) -> World:
        """Scene ``index`` as a one-scene world."""
        return self.select([range(self.num_windows)[index]])

    def equals(self, other: WindowSet) -> bool:
        if not WindowSet.equals(self, other) or not isinstance(other, World):
            return False
        names = _EXTRA_AGENT_FIELDS + ("has_predecessor",)
        return (
            all(
                np.array_equal(getattr(self, k), getattr(other, k), equal_nan=k in ("arc", "bend_angle"))
                for k in names
            )
            and self.dt == other.dt
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """:meth:`WindowSet.to_arrays` plus the ground truth (``world_*`` keys) and the config."""
        import json

        out = WindowSet.to_arrays(self)
        for k in _EXTRA_AGENT_FIELDS + ("has_predecessor",):
            out[f"world_{k}"] = getattr(self, k)
        out["world_dt"] = np.array([self.dt], dtype=np.float64)
        cfg = json.dumps(self.config.to_dict()) if self.config is not None else ""
        out["world_config"] = np.array([cfg], dtype=np.str_)
        return out

    @classmethod
    def from_arrays(cls, arrays) -> World:
        """Inverse of :meth:`to_arrays` (``arrays`` may be an ``np.load`` result)."""
        import json

        base = WindowSet.from_arrays(arrays)
        cfg = str(np.asarray(arrays["world_config"])[0])
        return cls(
            **{f.name: getattr(base, f.name) for f in fields(WindowSet)},
            **{k: np.asarray(arrays[f"world_{k}"]) for k in _EXTRA_AGENT_FIELDS + ("has_predecessor",)},
            dt=float(np.asarray(arrays["world_dt"])[0]),
            config=WorldConfig.from_dict(json.loads(cfg)) if cfg else None,
        )

    def to_window_set(self) -> WindowSet:
        """The plain :class:`WindowSet` part (drops the generator's ground truth)."""
        return WindowSet(**{f.name: getattr(self, f.name) for f in fields(WindowSet)})


class WorldItem(NamedTuple):
    """One world scene: like ``SceneItem`` plus ``predecessor_ids [n_i, pred_len]`` (scene-local)."""

    positions: np.ndarray
    index: int
    scene_id: str
    predecessor_ids: np.ndarray


class WorldDataset(SceneDataset):
    """:class:`~pns_plugin.data.eth_ucy.SceneDataset` over a :class:`World` whose items also hold
    the scene-local predecessor ids; :attr:`collate_fn` is :func:`collate_world`. Its items are
    accepted by ``collate_scenes`` too (which ignores the ids)."""

    def __init__(self, world: World, name: str = "") -> None:
        if not isinstance(world, World):
            raise TypeError(f"WorldDataset needs a World, got {type(world).__name__}")
        super().__init__(world, name)

    def __getitem__(self, index: int) -> WorldItem:
        item = super().__getitem__(index)
        return WorldItem(
            item.positions, item.index, item.scene_id, self.windows.local_predecessor_ids(item.index)
        )

    @property
    def collate_fn(self):
        return partial(collate_world, obs_len=self.obs_len)


def collate_world(items: Sequence[WorldItem | tuple], obs_len: int = 8) -> SceneBatch:
    """``collate_scenes`` plus ``predecessor_ids`` (``[N, pred_len]`` long, batch-global, ``-1``
    for none) from the 4th element of each item (scene-local ids)."""
    batch = collate_scenes(items, obs_len=obs_len)
    parts, start = [], 0
    for it in items:
        n = np.asarray(it[0]).shape[0]
        ids = np.asarray(it[3], dtype=np.int64) if len(it) > 3 and it[3] is not None else None
        if ids is None:
            ids = np.full((n, batch.pred_len), -1, dtype=np.int64)
        parts.append(np.where(ids >= 0, ids + start, -1))
        start += n
    ids = torch.from_numpy(np.concatenate(parts, axis=0)) if parts else None
    return replace(batch, predecessor_ids=ids)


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
        raise ValueError(
            f"make_world_splits: unknown split(s) {unknown}; valid: {sorted(_SPLIT_SEED_OFFSETS)}"
        )
    return {
        name: generate_world(replace(cfg, num_scenes=int(n), seed=cfg.seed + _SPLIT_SEED_OFFSETS[name]))
        for name, n in sizes.items()
    }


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
