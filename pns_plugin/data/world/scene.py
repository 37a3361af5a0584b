"""``World``: a generated world as a ``WindowSet`` plus the generator's ground truth (roles, predecessors)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.windows import WindowSet
from pns_plugin.data.world.config import WorldConfig

__all__ = ["World", "ROLE_DISTRACTOR", "ROLE_KEY_SUCCESSOR", "ROLE_KEY_PREDECESSOR", "ROLE_STREAM"]

#: ``World.role`` codes.
ROLE_DISTRACTOR = 0
ROLE_KEY_SUCCESSOR = 1
ROLE_KEY_PREDECESSOR = 2
ROLE_STREAM = 3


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
            raise InputError("invalid World: " + "; ".join(problems))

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




