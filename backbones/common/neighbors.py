"""Scene neighbour graphs (L∞ box and L2 radius) in pure torch, cost linear in the number of pairs.

PyG's :func:`torch_geometric.nn.radius_graph` needs ``pyg-lib`` or ``torch-cluster``, which are not
always installable. :func:`box_graph` (GATraj's square neighbourhood) is always computed here;
:func:`radius_graph` uses PyG when its compiled kernel is available and otherwise the same uniform
grid as :func:`box_graph`.

Edge convention (PyG, ``flow="source_to_target"``): ``edge_index[0]`` is the source ``j`` (the
neighbour), ``edge_index[1]`` the target ``i``; messages flow ``j → i``. Pairs never cross scenes.
The grid version returns the edges sorted by ``(target, source)``.

Both graph builders are excluded from ``torch.compile`` (:func:`torch.compiler.disable`): the number of
pairs depends on the data at every stage, so tracing them would only split the caller's graph many times.

The grid: agents are hashed into square cells of side ``≥`` the search distance, sorted by
``(scene, cell)``; for each agent the 9 cells around its own are looked up with ``searchsorted``,
the candidate pairs expanded, and the exact test applied. Memory and time grow with the number of
candidate pairs (at most 9 cells' worth per agent), not with ``N²``.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

from pns_plugin.core.errors import InputError

__all__ = ["box_graph", "radius_graph", "grid_candidate_pairs"]

#: Relative safety margin on the cell size, so that rounding never puts a true pair two cells apart.
_CELL_MARGIN = 1e-6


def _empty_edges(device: torch.device) -> Tensor:
    return torch.zeros(2, 0, dtype=torch.long, device=device)


def _check_inputs(pos: Tensor, batch: Tensor | None, name: str) -> Tensor:
    if pos.dim() != 2:
        raise InputError(f"{name}: pos must be [N, F], got shape {list(pos.shape)}")
    n = pos.shape[0]
    if batch is None:
        return torch.zeros(n, dtype=torch.long, device=pos.device)
    if batch.shape != (n,):
        raise InputError(f"{name}: batch must be [N] = [{n}], got shape {list(batch.shape)}")
    return batch.to(device=pos.device, dtype=torch.long)


def _grid_ranges(pos: Tensor, batch: Tensor, cell: float) -> tuple[Tensor, Tensor, Tensor]:
    """Hash agents into cells; for each agent and each of the 9 cells around its own, the range of
    agents (in cell-sorted order) that lie there.

    Returns:
        ``order [N]`` (agents sorted by (scene, cell)), ``start [N, 9]`` and ``count [N, 9]`` (a
        range of ``order``).
    """
    p = pos.detach().to(torch.float64)
    if not torch.isfinite(p).all():
        raise InputError("neighbour graph: positions must be finite (got NaN or inf)")
    g = torch.floor((p - p.min(dim=0).values) / cell).long()  # [N, 2] cell coordinates, >= 0
    # Compress each axis to the occupied cell columns/rows, so the key stays small for any extent.
    ux, ix = torch.unique(g[:, 0], return_inverse=True)
    uy, iy = torch.unique(g[:, 1], return_inverse=True)
    kx, ky = ux.numel(), uy.numel()
    num_scenes = int(batch.max()) + 1
    if num_scenes * kx * ky >= 2**62:
        raise InputError("neighbour graph: too many occupied cells for a 64-bit cell key")
    key = (batch * kx + ix) * ky + iy
    order = torch.argsort(key, stable=True)
    sorted_key = key[order]

    def lookup(values: Tensor, query: Tensor) -> tuple[Tensor, Tensor]:
        at = torch.searchsorted(values, query)
        found = values[at.clamp(max=values.numel() - 1)] == query
        return at, found & (at < values.numel())

    starts, counts = [], []
    for dx in (-1, 0, 1):
        jx, okx = lookup(ux, g[:, 0] + dx)
        for dy in (-1, 0, 1):
            jy, oky = lookup(uy, g[:, 1] + dy)
            query = (batch * kx + jx) * ky + jy
            lo = torch.searchsorted(sorted_key, query, right=False)
            hi = torch.searchsorted(sorted_key, query, right=True)
            starts.append(lo)
            counts.append(torch.where(okx & oky, hi - lo, torch.zeros_like(lo)))
    return order, torch.stack(starts, 1), torch.stack(counts, 1)


def _expand(order: Tensor, start: Tensor, count: Tensor, first_agent: int) -> tuple[Tensor, Tensor]:
    """Candidate ``(source, target)`` pairs of the agents ``first_agent …`` whose ranges are given."""
    device = order.device
    start, count = start.reshape(-1), count.reshape(-1)
    total = int(count.sum())
    rows = torch.arange(first_agent, first_agent + count.numel() // 9, device=device)
    target = rows.repeat_interleave(9).repeat_interleave(count, output_size=total)
    first = torch.cumsum(count, 0) - count
    offset = torch.arange(total, device=device) - first.repeat_interleave(count, output_size=total)
    source = order[start.repeat_interleave(count, output_size=total) + offset]
    return source, target


def _grid_chunks(pos: Tensor, batch: Tensor, cell: float, max_pairs: int) -> Iterator[tuple[Tensor, Tensor]]:
    """Candidate pairs in chunks of consecutive targets holding about ``max_pairs`` pairs each."""
    order, start, count = _grid_ranges(pos, batch, cell)
    per_agent = count.sum(1)
    cum = torch.cumsum(per_agent, 0)
    n = pos.shape[0]
    a = 0
    while a < n:
        base = int(cum[a - 1]) if a else 0
        b = int(torch.searchsorted(cum, torch.tensor(base + max_pairs, device=cum.device), right=True))
        b = min(max(b, a + 1), n)
        yield _expand(order, start[a:b], count[a:b], a)
        a = b


def grid_candidate_pairs(pos: Tensor, batch: Tensor, cell: float) -> tuple[Tensor, Tensor]:
    """All pairs ``(source, target)`` of the same scene whose grid cells touch (9-neighbourhood).

    Every pair with ``|Δx| ≤ cell`` and ``|Δy| ≤ cell`` is included (self pairs too), sorted by
    target; the caller applies the exact distance test. (The graph functions below do the same in
    chunks, so that the candidates never have to be held all at once.)

    Args:
        pos: ``[N, 2]`` positions.
        batch: ``[N]`` long scene index of each agent (any order).
        cell: cell side (> 0), at least the search distance.

    Returns:
        ``(source [P], target [P])`` long tensors.
    """
    if pos.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=pos.device)
        return empty, empty.clone()
    order, start, count = _grid_ranges(pos, batch, cell)
    return _expand(order, start, count, 0)


def _filtered_graph(pos: Tensor, batch: Tensor, cell: float, keep_fn, max_pairs: int) -> Tensor:
    """Run ``keep_fn(source, target) -> bool [P]`` chunk by chunk; edges sorted by (target, source)."""
    n = pos.shape[0]
    kept = []
    for source, target in _grid_chunks(pos, batch, cell, max_pairs):
        keep = keep_fn(source, target)
        source, target = source[keep], target[keep]
        perm = torch.argsort(target * n + source)
        kept.append(torch.stack([source[perm], target[perm]], 0))
    return torch.cat(kept, 1) if kept else _empty_edges(pos.device)


#: Candidate pairs examined at once (bounds the temporary memory to a few tens of MB).
CHUNK_PAIRS = 1 << 20


@torch.compiler.disable  # data-dependent sizes throughout: one graph break instead of ten
def box_graph(pos: Tensor, batch: Tensor | None = None, half_width: float = 10.0, loop: bool = False) -> Tensor:
    """Pairs of agents of the same scene inside an axis-aligned square (L∞ ball), boundary included.

    ``j`` is a neighbour of ``i`` when ``|x_i − x_j| ≤ half_width`` and ``|y_i − y_j| ≤ half_width``
    (GATraj's ``neighbor_thred`` rule; the official code excludes a pair only when a difference is
    ``> half_width``).

    Args:
        pos: ``[N, 2]`` positions (metres).
        batch: ``[N]`` long scene index of each agent, or ``None`` for one scene.
        half_width: half the side of the square (``≥ 0``).
        loop: keep the self pairs ``i → i``.

    Returns:
        ``edge_index [2, E]`` long, ``[0]`` = source ``j``, ``[1]`` = target ``i``, sorted by
        ``(target, source)``.
    """
    batch = _check_inputs(pos, batch, "box_graph")
    if pos.shape[-1] != 2:
        raise InputError(f"box_graph: pos must be [N, 2], got shape {list(pos.shape)}")
    if half_width < 0:
        raise InputError(f"box_graph: half_width must be >= 0, got {half_width}")
    if pos.shape[0] == 0:
        return _empty_edges(pos.device)
    cell = float(half_width) * (1 + _CELL_MARGIN) if half_width > 0 else 1.0
    pos_d = pos.detach()

    def keep_fn(source: Tensor, target: Tensor) -> Tensor:
        keep = ((pos_d[target] - pos_d[source]).abs() <= half_width).all(dim=-1)
        return keep if loop else keep & (source != target)

    return _filtered_graph(pos_d, batch, cell, keep_fn, CHUNK_PAIRS)


def _pyg_radius_available() -> bool:
    try:
        import torch_geometric.typing as pyg_typing
    except ImportError:  # pragma: no cover - torch_geometric is an optional dependency
        return False
    flags = ("WITH_RADIUS", "WITH_TORCH_CLUSTER", "WITH_TORCH_CLUSTER_BATCH_SIZE")
    return any(bool(getattr(pyg_typing, flag, False)) for flag in flags)


@torch.compiler.disable  # data-dependent sizes throughout: one graph break instead of ten
def radius_graph(
    pos: Tensor,
    r: float,
    batch: Tensor | None = None,
    loop: bool = False,
    max_num_neighbors: int | None = None,
    use_pyg: bool | None = None,
) -> Tensor:
    """Pairs of agents of the same scene closer than ``r`` (L2, strict ``<`` as in torch-cluster).

    Uses :func:`torch_geometric.nn.radius_graph` when its compiled kernel (pyg-lib or torch-cluster)
    is importable, else a pure-torch uniform grid (works in any dimension ``F``; the grid is built
    on the first two coordinates and the exact test uses all of them).

    Args:
        pos: ``[N, F]`` positions.
        r: radius (``> 0``).
        batch: ``[N]`` long scene index, or ``None`` for one scene.
        loop: keep the self pairs.
        max_num_neighbors: keep at most this many neighbours per target; ``None`` keeps all. The
            grid version keeps the nearest ones (ties broken by index); PyG's kernels keep the first
            ones they find.
        use_pyg: force (``True``) or forbid (``False``) the PyG kernel; ``None`` picks automatically.

    Returns:
        ``edge_index [2, E]`` long, ``[0]`` = source ``j``, ``[1]`` = target ``i``.
    """
    batch = _check_inputs(pos, batch, "radius_graph")
    if r <= 0:
        raise InputError(f"radius_graph: r must be > 0, got {r}")
    n = pos.shape[0]
    if n == 0:
        return _empty_edges(pos.device)
    automatic = use_pyg is None
    if use_pyg or (automatic and _pyg_radius_available()):
        try:
            from torch_geometric.nn import radius_graph as pyg_radius_graph

            limit = n if max_num_neighbors is None else max_num_neighbors
            return pyg_radius_graph(pos, r, batch, loop=loop, max_num_neighbors=limit)
        except ImportError:
            if not automatic:
                raise
    pos_d = pos.detach()
    grid_pos = pos_d[:, :2] if pos.shape[1] >= 2 else torch.cat([pos_d, torch.zeros_like(pos_d)], 1)
    r2 = float(r) * float(r)

    def keep_fn(source: Tensor, target: Tensor) -> Tensor:
        keep = (pos_d[target] - pos_d[source]).pow(2).sum(-1) < r2
        return keep if loop else keep & (source != target)

    edge_index = _filtered_graph(grid_pos, batch, float(r) * (1 + _CELL_MARGIN), keep_fn, CHUNK_PAIRS)
    if max_num_neighbors is None or edge_index.shape[1] == 0:
        return edge_index
    source, target = edge_index
    dist2 = (pos_d[target] - pos_d[source]).pow(2).sum(-1)
    # nearest first within each target; edges are already sorted by (target, source) and the sorts
    # below are stable, so ties keep the smaller source index
    by_dist = torch.argsort(dist2, stable=True)
    perm = by_dist[torch.argsort(target[by_dist], stable=True)]
    counts = torch.bincount(target, minlength=n)
    rank = torch.arange(target.numel(), device=pos.device) - (torch.cumsum(counts, 0) - counts)[target[perm]]
    chosen = perm[rank < max_num_neighbors]
    return edge_index[:, chosen.sort().values]
