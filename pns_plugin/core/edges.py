"""``CandidateEdges``: the flat successor→candidate pair list that every PnS computation runs on."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from torch import Tensor

from pns_plugin.core.errors import InputError

__all__ = ["CandidateEdges", "debug_checks", "DEBUG_ENV"]

#: ``PNS_DEBUG=1`` range-checks every edge list, also on an accelerator and under ``torch.compile``
#: (each check reads the indices' min/max back to the host: a device sync and a graph break).
DEBUG_ENV = "PNS_DEBUG"


def debug_checks() -> bool:
    """Whether ``PNS_DEBUG`` is set (read on every call, so tests and users can switch it at run time)."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _range_checks_wanted(index: Tensor) -> bool:
    """Range checks cost a host read of ``min``/``max``: free on CPU in eager mode, a device sync on an
    accelerator and a graph break under ``torch.compile``; those two only run them with ``PNS_DEBUG=1``."""
    if debug_checks():
        return True
    return index.device.type == "cpu" and not torch.compiler.is_compiling()


@dataclass
class CandidateEdges:
    """Successor→candidate pairs.

    Dense padded batches (one target per sample, neighbours padded) and sparse scene graphs (every
    agent a successor, its graph neighbours its candidates) both become this one structure, so the
    cost of PnS grows with the number of pairs ``E`` rather than with the square of the batch.

    Attributes:
        successor_index: ``[E]`` long, index into the ``S`` successors.
        candidate_index: ``[E]`` long, index into the ``C`` candidates (the candidate pool).
        num_successors: ``S``.
        num_candidates: ``C``.
    """

    successor_index: Tensor
    candidate_index: Tensor
    num_successors: int
    num_candidates: int

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_edges(self) -> int:
        return int(self.successor_index.numel())

    def validate(self) -> None:
        """Shapes and dtypes always; index ranges on CPU in eager mode, elsewhere with ``PNS_DEBUG=1``."""
        s, c = self.successor_index, self.candidate_index
        if s.dim() != 1 or c.dim() != 1 or s.shape != c.shape:
            raise InputError(
                "CandidateEdges: successor_index and candidate_index must be 1-D of equal length, got "
                f"{tuple(s.shape)} and {tuple(c.shape)}"
            )
        if s.dtype != torch.long or c.dtype != torch.long:
            raise InputError(f"CandidateEdges: indices must be torch.long, got {s.dtype} and {c.dtype}")
        if s.numel() and _range_checks_wanted(s):
            if int(s.min()) < 0 or int(s.max()) >= self.num_successors:
                raise InputError(
                    f"CandidateEdges: successor_index must lie in [0, {self.num_successors}), "
                    f"got range [{int(s.min())}, {int(s.max())}]"
                )
            if int(c.min()) < 0 or int(c.max()) >= self.num_candidates:
                raise InputError(
                    f"CandidateEdges: candidate_index must lie in [0, {self.num_candidates}), "
                    f"got range [{int(c.min())}, {int(c.max())}]"
                )

    def select(self, keep: Tensor) -> CandidateEdges:
        """The edges where the bool mask ``keep [E]`` is True."""
        return CandidateEdges(
            self.successor_index[keep], self.candidate_index[keep], self.num_successors, self.num_candidates
        )

    def to(self, device) -> CandidateEdges:
        return CandidateEdges(
            self.successor_index.to(device), self.candidate_index.to(device), self.num_successors,
            self.num_candidates,
        )

    def degree(self) -> Tensor:
        """``[S]`` number of candidates of each successor."""
        return torch.bincount(self.successor_index, minlength=self.num_successors)

    @classmethod
    def from_edge_index(cls, edge_index: Tensor, num_nodes: int, flow: str = "source_to_target") -> CandidateEdges:
        """From a PyTorch Geometric ``edge_index [2, E]`` over one node set of ``num_nodes`` agents.

        PyG's flow convention decides the direction. With ``flow="source_to_target"`` (PyG's default)
        the column ``(j, i)`` is the edge ``j → i``: messages flow from ``j`` into ``i``, so ``i``
        (``edge_index[1]``) is the successor and ``j`` (``edge_index[0]``) one of its candidate
        predecessors. With ``flow="target_to_source"`` the rows swap (``edge_index[0]`` is the
        successor). Self loops ``i → i`` are dropped (an agent is never its own predecessor);
        duplicate columns are kept as given. Both index spaces are the graph's nodes, so
        ``successor`` and ``candidates`` of :class:`~pns_plugin.core.module.PnSInputs` are the same
        ``[num_nodes, D]`` tensor.

        Args:
            edge_index: ``[2, E]`` integer tensor.
            num_nodes: ``N``.
            flow: ``"source_to_target"`` or ``"target_to_source"``, as in PyG's ``MessagePassing``.
        """
        if edge_index.dim() != 2 or edge_index.shape[0] != 2:
            raise InputError(f"from_edge_index expects edge_index [2, E], got {tuple(edge_index.shape)}")
        if edge_index.dtype.is_floating_point or edge_index.dtype == torch.bool:
            raise InputError(f"from_edge_index expects integer node indices, got {edge_index.dtype}")
        if flow == "source_to_target":
            candidate, successor = edge_index[0], edge_index[1]
        elif flow == "target_to_source":
            successor, candidate = edge_index[0], edge_index[1]
        else:
            raise InputError(f"from_edge_index: flow must be 'source_to_target' or 'target_to_source', got {flow!r}")
        keep = successor != candidate
        return cls(successor[keep].long(), candidate[keep].long(), int(num_nodes), int(num_nodes))

    @classmethod
    def from_padded(cls, candidate_ids: Tensor, num_candidates: int) -> CandidateEdges:
        """From a padded matrix ``candidate_ids [S, C_max]`` of pool indices, ``-1`` for padding."""
        if candidate_ids.dim() != 2:
            raise InputError(f"from_padded expects candidate_ids [S, C_max], got {tuple(candidate_ids.shape)}")
        succ, slot = (candidate_ids >= 0).nonzero(as_tuple=True)
        return cls(succ, candidate_ids[succ, slot].long(), candidate_ids.shape[0], num_candidates)

    @classmethod
    def from_dense_mask(cls, mask: Tensor) -> CandidateEdges:
        """From ``mask [S, A]`` over a pool laid out as ``S × A`` rows (pool index ``s * A + a``).

        This is the layout of a padded batch: sample ``s`` has ``A`` agent rows, and ``mask[s, a]``
        says whether row ``a`` is a candidate predecessor of that sample's target.
        """
        if mask.dim() != 2 or mask.dtype != torch.bool:
            raise InputError(f"from_dense_mask expects a bool mask [S, A], got {mask.dtype} {tuple(mask.shape)}")
        succ, slot = mask.nonzero(as_tuple=True)
        return cls(succ, succ * mask.shape[1] + slot, mask.shape[0], mask.numel())

    @classmethod
    def within_groups(cls, group: Tensor, exclude_self: bool = True) -> CandidateEdges:
        """Every ordered pair of agents that share a group (scene), the successor itself excluded.

        Args:
            group: ``[N]`` long group index of each agent (need not be sorted).
            exclude_self: drop the pairs ``i → i``.

        Cost is ``Σ_g n_g²``; for large scenes use a neighbourhood graph instead.
        """
        n = group.numel()
        if n == 0:
            empty = group.new_zeros(0, dtype=torch.long)
            return cls(empty, empty.clone(), 0, 0)
        order = torch.argsort(group, stable=True)
        sorted_group = group[order]
        counts = torch.unique_consecutive(sorted_group, return_counts=True)[1]
        starts = torch.cumsum(counts, 0) - counts
        per_agent_count = counts.repeat_interleave(counts)  # [N] size of own group, sorted order
        per_agent_start = starts.repeat_interleave(counts)
        succ_sorted = torch.arange(n, device=group.device).repeat_interleave(per_agent_count)
        offsets = torch.arange(int(per_agent_count.sum()), device=group.device)
        offsets = offsets - torch.repeat_interleave(torch.cumsum(per_agent_count, 0) - per_agent_count,
                                                    per_agent_count)
        cand_sorted = per_agent_start.repeat_interleave(per_agent_count) + offsets
        succ, cand = order[succ_sorted], order[cand_sorted]
        if exclude_self:
            keep = succ != cand
            succ, cand = succ[keep], cand[keep]
        return cls(succ, cand, n, n)
