"""Observation windows ("scenes") cut from pedestrian trajectory tables, GATraj protocol.

A *table* is a float array ``[K, 4]`` with columns ``(frame, ped, x, y)`` (one row per annotated
(frame, pedestrian) observation), as returned by the readers in :mod:`pns_plugin.data.pedestrian.eth_ucy`.

GATraj protocol (``get_data_index`` / ``get_seq_from_index_balance`` of the official code, see
``shared/research/gatraj.md`` §1.3), implemented by :func:`extract_windows`:

* ``T = obs_len + pred_len`` samples (8 + 12 = 20 by default); consecutive samples are ``skip`` frame
  ids apart (6 for the SR-LSTM ETH file, 10 for every other file: 0.4 s in both cases).
* Every annotated frame is a candidate start (stride 1 sampled step); windows overlap heavily.
* A pedestrian enters the window starting at frame ``s`` only if it is annotated at *all* ``T``
  frames ``s, s + skip, ..., s + (T-1)·skip``; partial tracks are dropped, never padded.
* A window is kept when at least one pedestrian enters it (which implies that the end frame
  ``s + (T-1)·skip`` exists). On all 8 SR-LSTM files this gives exactly the same windows as
  GATraj's own rule ("the end frame exists and some pedestrian is present at the start and at the
  end frame"): no window there ends up with zero complete tracks (checked by brute force).
* Single-agent windows are kept (GATraj). ``min_agents=2`` drops them, as Social-GAN's loader does
  (``num_peds_considered > min_ped`` with ``min_ped = 1``).

GATraj's extra test ``x(t=obs_len-1) != 0`` (its zero "absent" sentinel; the coordinate the code
calls x is CSV row 3, i.e. our ``y`` channel) is available as ``drop_zero_last_obs=True``. It does
**not** change any count on the 8 SR-LSTM files: a handful of exact-zero coordinates exist there,
but none falls on the last observed step of a complete track (checked on both channels), so it is
off by default.

Not reproduced: GATraj's ``train_index = data_index[:, int(n*val_fraction)+1:]`` drops one
(randomly chosen) window from both train and test; here every valid window is kept.

The extraction is vectorised: rows are sorted by (ped, frame), a "link" marks consecutive rows of
the same pedestrian exactly ``skip`` frames apart, and a sliding sum (cumsum difference) over
``T - 1`` links finds every complete track in one pass. This is equivalent to a dense frame × ped
presence grid with a sliding-window sum, but needs no grid (the frames of different pedestrians need
not share one residue modulo ``skip``; the SR-LSTM ETH file mixes three). One pedestrian's samples
must: a sample between two of its grid points would unlink them and hide every window across it, so
it is an error naming the pedestrian and the frames (none of the 82 shipped ETH/UCY files has one:
every per-pedestrian step there is exactly the file's skip).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pns_plugin.core.errors import InputError

__all__ = [
    "WindowSet",
    "extract_windows",
    "infer_skip",
    "concat_windowsets",
]

_ARRAY_FIELDS = ("positions", "offsets", "window_frames", "source", "agent_ids")


@dataclass(eq=False)
class WindowSet:
    """All windows of one or several trajectory files, agents flattened along one axis.

    Window ``w`` holds agents ``offsets[w]:offsets[w + 1]``.

    Attributes:
        positions: float32 ``[A, T, 2]`` absolute positions in metres, ``T = obs_len + pred_len``.
        offsets: int64 ``[W + 1]`` window offsets along ``A`` (``offsets[0] == 0``).
        window_frames: int64 ``[W]`` frame id of each window's first sample.
        source: int64 ``[W]`` index into ``files`` of each window's file.
        agent_ids: int64 ``[A]`` pedestrian id (as in the file) of each agent.
        files: paths of the source files.
        obs_len: observed steps (8).
        pred_len: predicted steps (12).
        skips: frame-id step of each file (``len == len(files)``).
        file_sha256: sha256 of each file's bytes (empty strings when unknown).
        file_names: short name of each file (used in scene ids).
        min_agents: smallest number of agents a kept window has (1 = GATraj, 2 = Social-GAN).
    """

    positions: np.ndarray
    offsets: np.ndarray
    window_frames: np.ndarray
    source: np.ndarray
    agent_ids: np.ndarray
    files: list[str] = field(default_factory=list)
    obs_len: int = 8
    pred_len: int = 12
    skips: list[int] = field(default_factory=list)
    file_sha256: list[str] = field(default_factory=list)
    file_names: list[str] = field(default_factory=list)
    min_agents: int = 1

    # ------------------------------------------------------------------ construction / checks
    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float32)
        self.offsets = np.ascontiguousarray(self.offsets, dtype=np.int64)
        self.window_frames = np.ascontiguousarray(self.window_frames, dtype=np.int64)
        self.source = np.ascontiguousarray(self.source, dtype=np.int64)
        self.agent_ids = np.ascontiguousarray(self.agent_ids, dtype=np.int64)
        self.files = [os.fspath(f) for f in self.files]
        n = len(self.files)
        if not self.skips:
            self.skips = [0] * n
        if not self.file_sha256:
            self.file_sha256 = [""] * n
        if not self.file_names:
            self.file_names = [os.path.basename(f) for f in self.files]
        self.skips = [int(s) for s in self.skips]
        self.validate()

    @classmethod
    def empty(cls, obs_len: int = 8, pred_len: int = 12, **kwargs) -> WindowSet:
        """A set with no windows (file metadata may still be given)."""
        return cls(
            positions=np.zeros((0, obs_len + pred_len, 2), np.float32),
            offsets=np.zeros(1, np.int64),
            window_frames=np.zeros(0, np.int64),
            source=np.zeros(0, np.int64),
            agent_ids=np.zeros(0, np.int64),
            obs_len=obs_len,
            pred_len=pred_len,
            **kwargs,
        )

    def validate(self) -> None:
        """Check the structural invariants; raises ``ValueError`` when one is broken."""
        t = self.obs_len + self.pred_len
        w = self.window_frames.shape[0]
        problems = []
        if self.positions.ndim != 3 or self.positions.shape[1:] != (t, 2):
            problems.append(f"positions has shape {self.positions.shape}, expected [A, {t}, 2]")
        if self.offsets.shape != (w + 1,):
            problems.append(f"offsets has shape {self.offsets.shape}, expected [{w + 1}]")
        elif self.offsets[0] != 0 or self.offsets[-1] != self.positions.shape[0]:
            problems.append("offsets must start at 0 and end at the number of agents")
        elif w and np.any(np.diff(self.offsets) < 0):
            problems.append("offsets must be non-decreasing")
        if self.source.shape != (w,):
            problems.append(f"source has shape {self.source.shape}, expected [{w}]")
        elif w and (self.source.min() < 0 or self.source.max() >= len(self.files)):
            problems.append("source indexes outside files")
        if self.agent_ids.shape != (self.positions.shape[0],):
            problems.append(
                f"agent_ids has shape {self.agent_ids.shape}, expected [{self.positions.shape[0]}]"
            )
        n = len(self.files)
        if len(self.skips) != n or len(self.file_sha256) != n or len(self.file_names) != n:
            problems.append("skips, file_sha256 and file_names must have one entry per file")
        if problems:
            raise InputError("invalid WindowSet: " + "; ".join(problems))

    # ------------------------------------------------------------------ sizes
    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len

    @property
    def num_windows(self) -> int:
        return int(self.window_frames.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def agents_per_window(self) -> np.ndarray:
        """int64 ``[W]`` number of agents of each window."""
        return np.diff(self.offsets)

    @property
    def num_single_agent_windows(self) -> int:
        return int(np.count_nonzero(self.agents_per_window == 1))

    def __len__(self) -> int:
        return self.num_windows

    # ------------------------------------------------------------------ access
    def window(self, index: int) -> np.ndarray:
        """float32 ``[n_i, T, 2]`` positions of window ``index`` (a view)."""
        index = range(self.num_windows)[index]
        return self.positions[self.offsets[index] : self.offsets[index + 1]]

    def scene_id(self, index: int) -> str:
        """``"<file name>:<start frame>"`` for window ``index``."""
        index = range(self.num_windows)[index]
        return f"{self.file_names[self.source[index]]}:{int(self.window_frames[index])}"

    def per_file_counts(self) -> list[tuple[int, int]]:
        """``(windows, agents)`` of each file."""
        n = len(self.files)
        wins = np.bincount(self.source, minlength=n)
        agents = np.bincount(self.source, weights=self.agents_per_window, minlength=n).astype(np.int64)
        return [(int(a), int(b)) for a, b in zip(wins, agents)]

    def select(self, indices: Sequence[int] | np.ndarray) -> WindowSet:
        """A new set holding windows ``indices`` (in that order); file metadata is kept whole."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        counts = self.agents_per_window[idx]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows = _ranges(self.offsets[idx], counts)
        return WindowSet(
            positions=self.positions[rows],
            offsets=offsets,
            window_frames=self.window_frames[idx],
            source=self.source[idx],
            agent_ids=self.agent_ids[rows],
            files=list(self.files),
            obs_len=self.obs_len,
            pred_len=self.pred_len,
            skips=list(self.skips),
            file_sha256=list(self.file_sha256),
            file_names=list(self.file_names),
            min_agents=self.min_agents,
        )

    def equals(self, other: WindowSet) -> bool:
        """Exact equality of every array and of the metadata."""
        return (
            all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _ARRAY_FIELDS)
            and self.files == other.files
            and self.obs_len == other.obs_len
            and self.pred_len == other.pred_len
            and self.min_agents == other.min_agents
            and self.skips == other.skips
            and self.file_sha256 == other.file_sha256
            and self.file_names == other.file_names
        )

    # ------------------------------------------------------------------ (de)serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain numpy arrays (no object dtype), e.g. for ``np.savez``."""
        out = {k: getattr(self, k) for k in _ARRAY_FIELDS}
        out["files"] = np.array(self.files, dtype=np.str_).reshape(-1)
        out["file_names"] = np.array(self.file_names, dtype=np.str_).reshape(-1)
        out["file_sha256"] = np.array(self.file_sha256, dtype=np.str_).reshape(-1)
        out["skips"] = np.array(self.skips, dtype=np.int64).reshape(-1)
        out["meta"] = np.array([self.obs_len, self.pred_len, self.min_agents], dtype=np.int64)
        return out

    @classmethod
    def from_arrays(cls, arrays) -> WindowSet:
        """Inverse of :meth:`to_arrays` (``arrays`` may be an ``np.load`` result)."""
        obs_len, pred_len, min_agents = (int(v) for v in arrays["meta"])
        return cls(
            **{k: np.asarray(arrays[k]) for k in _ARRAY_FIELDS},
            files=[str(s) for s in arrays["files"]],
            obs_len=obs_len,
            pred_len=pred_len,
            skips=[int(s) for s in arrays["skips"]],
            file_sha256=[str(s) for s in arrays["file_sha256"]],
            file_names=[str(s) for s in arrays["file_names"]],
            min_agents=min_agents,
        )


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for every (s, c), vectorised."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    seg_start = np.cumsum(counts) - counts
    return np.repeat(np.asarray(starts, np.int64) - seg_start, counts) + np.arange(total, dtype=np.int64)


def concat_windowsets(sets: Sequence[WindowSet]) -> WindowSet:
    """Concatenate several sets (their files are appended; ``source`` is shifted accordingly)."""
    sets = list(sets)
    if not sets:
        raise InputError("concat_windowsets needs at least one WindowSet")
    first = sets[0]
    for s in sets[1:]:
        if (s.obs_len, s.pred_len) != (first.obs_len, first.pred_len):
            raise InputError(
                f"cannot concatenate windows of obs/pred {s.obs_len}/{s.pred_len} "
                f"with {first.obs_len}/{first.pred_len}"
            )
    file_shift = np.cumsum([0] + [len(s.files) for s in sets[:-1]])
    agent_shift = np.cumsum([0] + [s.num_agents for s in sets[:-1]])
    offsets = [np.zeros(1, np.int64)] + [s.offsets[1:] + a for s, a in zip(sets, agent_shift)]
    return WindowSet(
        positions=np.concatenate([s.positions for s in sets]),
        offsets=np.concatenate(offsets),
        window_frames=np.concatenate([s.window_frames for s in sets]),
        source=np.concatenate([s.source + f for s, f in zip(sets, file_shift)]),
        agent_ids=np.concatenate([s.agent_ids for s in sets]),
        files=[f for s in sets for f in s.files],
        obs_len=first.obs_len,
        pred_len=first.pred_len,
        skips=[k for s in sets for k in s.skips],
        file_sha256=[h for s in sets for h in s.file_sha256],
        file_names=[n for s in sets for n in s.file_names],
        min_agents=max(s.min_agents for s in sets),
    )


def _sorted_by_ped(table: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    frames = table[:, 0].astype(np.int64)
    peds = table[:, 1].astype(np.int64)
    order = np.lexsort((frames, peds))
    return order, frames[order], peds[order]


def infer_skip(table: np.ndarray) -> int | None:
    """Most common frame-id step between consecutive samples of the same pedestrian.

    Returns ``None`` when no pedestrian has two samples. Ties go to the smaller step.
    """
    table = np.asarray(table)
    if table.shape[0] < 2:
        return None
    _, f, p = _sorted_by_ped(table)
    same = p[1:] == p[:-1]
    steps = (f[1:] - f[:-1])[same]
    steps = steps[steps > 0]
    if steps.size == 0:
        return None
    values, counts = np.unique(steps, return_counts=True)
    return int(values[np.argmax(counts)])


def _check_on_grid(f: np.ndarray, p: np.ndarray, skip: int, file: str | os.PathLike) -> None:
    """Every sample of a pedestrian on one grid of step ``skip``: consecutive samples (``f``, ``p``
    sorted by ped, then frame) a multiple of ``skip`` apart. A sample between two grid points would
    unlink its neighbours and silently hide the windows across it, so it is an error naming the
    pedestrian and both frames (``DataFormatError`` naming ``file`` when given, else ``InputError``)."""
    same = p[1:] == p[:-1]
    off = np.flatnonzero(same & ((f[1:] - f[:-1]) % skip != 0))
    if not off.size:
        return
    i = int(off[0])
    detail = (f"pedestrian {int(p[i])} has samples at frames {int(f[i])} and {int(f[i + 1])}, {int(f[i + 1] - f[i])} "
              f"apart; expected every sample of a pedestrian on one grid of frame step {skip} (a sample between two "
              "grid points would hide the windows across it)")
    if os.fspath(file):
        from pns_plugin.data.errors import DataFormatError

        raise DataFormatError(file, detail, field="frame")
    raise InputError(detail)


def extract_windows(
    table: np.ndarray,
    skip: int,
    *,
    obs_len: int = 8,
    pred_len: int = 12,
    min_agents: int = 1,
    drop_zero_last_obs: bool = False,
    file: str | os.PathLike = "",
    file_name: str | None = None,
    sha256: str = "",
) -> WindowSet:
    """Cut every GATraj-protocol window out of one table (see the module docstring).

    Args:
        table: ``[K, 4]`` ``(frame, ped, x, y)``; integer-valued frame and ped ids, no duplicated
            (frame, ped) pair (the readers guarantee both); a pedestrian's samples a multiple of ``skip``
            apart (gaps allowed), else an error naming the pedestrian and frames (see :func:`_check_on_grid`).
        skip: frame-id step between consecutive samples (6 for SR-LSTM ETH, 10 otherwise).
        obs_len, pred_len: window length ``T = obs_len + pred_len``.
        min_agents: keep a window only if it has at least this many complete tracks (1 keeps
            single-agent windows as GATraj does; 2 drops them as Social-GAN does).
        drop_zero_last_obs: also drop agents whose ``y`` (CSV row 3, GATraj's "x") is exactly 0 at
            step ``obs_len - 1``, GATraj's sentinel test. It changes no count on the ETH/UCY files.
        file, file_name, sha256: metadata stored in the result (one file, ``source == 0``).

    Returns:
        A :class:`WindowSet`; windows sorted by start frame, agents inside a window by ped id.
    """
    if obs_len < 1 or pred_len < 0:
        raise InputError(f"need obs_len >= 1 and pred_len >= 0, got {obs_len} and {pred_len}")
    if int(skip) != skip or skip <= 0:
        raise InputError(f"skip must be a positive integer, got {skip!r}")
    skip = int(skip)
    min_agents = max(int(min_agents), 1)
    table = np.asarray(table, dtype=np.float64)
    if table.ndim != 2 or table.shape[1] != 4:
        raise InputError(f"table must have shape [K, 4] (frame, ped, x, y), got {table.shape}")
    t = obs_len + pred_len
    meta = dict(
        files=[os.fspath(file)],
        skips=[skip],
        file_sha256=[sha256],
        file_names=[file_name if file_name is not None else os.path.basename(os.fspath(file))],
        min_agents=min_agents,
    )
    k = table.shape[0]
    order, f, p = _sorted_by_ped(table)
    _check_on_grid(f, p, skip, file)
    if k < t:
        return WindowSet.empty(obs_len, pred_len, **meta)

    xy = table[order, 2:4]
    link = (p[1:] == p[:-1]) & (f[1:] - f[:-1] == skip)  # [K-1]
    c = np.concatenate([[0], np.cumsum(link, dtype=np.int64)])  # c[i] = links before row i
    # Row i starts a complete track iff links i .. i+T-2 all hold.
    complete = (c[t - 1 :] - c[: k - t + 1]) == t - 1  # [K - T + 1]
    starts = np.flatnonzero(complete)
    if drop_zero_last_obs and starts.size:
        starts = starts[xy[starts + obs_len - 1, 1] != 0.0]

    start_frame = f[starts]
    ped = p[starts]
    by_window = np.lexsort((ped, start_frame))
    starts, start_frame, ped = starts[by_window], start_frame[by_window], ped[by_window]
    frames_u, counts = np.unique(start_frame, return_counts=True)
    if min_agents > 1 and frames_u.size:
        keep_w = counts >= min_agents
        keep_a = np.repeat(keep_w, counts)
        starts, ped = starts[keep_a], ped[keep_a]
        frames_u, counts = frames_u[keep_w], counts[keep_w]

    positions = xy[starts[:, None] + np.arange(t)[None, :]].astype(np.float32)  # [A, T, 2]
    return WindowSet(
        positions=positions.reshape(-1, t, 2),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        window_frames=frames_u.astype(np.int64),
        source=np.zeros(frames_u.shape[0], np.int64),
        agent_ids=ped.astype(np.int64),
        obs_len=obs_len,
        pred_len=pred_len,
        **meta,
    )
