"""``SuccessorFrameEncoder``: PnS's own motion encoder (Eq. 4–5), every trace seen from the successor.

The paper extracts ``h^i``, ``h^j`` and ``h^p`` with "a stack of MLP, GRU, and self-attention layers"
(Fig. 2): ``h^o_t = GRU(MLP(X^o_t))`` (Eq. 4), then ``h^o_t = h^o_t + SelfAtt(h^o_t)`` (Eq. 5). This
module is that stack, owned by PnS, so the tracer reads encodings that say *where* each candidate
moved relative to the successor (a backbone that encodes each agent's own velocities, as GATraj does,
says almost nothing about it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.geometry import to_successor_frame
from pns_plugin.core.labels import heading_from_trace, last_valid
from pns_plugin.core.segment import SegmentLayout
from pns_plugin.core.tracer import mlp, reset_mlp

__all__ = ["SuccessorFrameEncoder", "SuccessorFrameEncoding"]


@dataclass
class SuccessorFrameEncoding:
    """What :class:`SuccessorFrameEncoder` returns.

    Attributes:
        successor: ``[S, D]`` ``h^i``: the successor's state at the current (last observed) step.
        candidates: ``[E, D]`` ``h^p`` of every pair: candidate ``p`` encoded in its successor's frame,
            at the current step (one row per edge, in edge order).
        tokens: ``[S, T_h, D]`` the successor's per-step states ``h^i_t`` (Eq. 1's keys and values).
        token_mask: ``[S, T_h]`` bool, the steps at which the successor was observed.
    """

    successor: Tensor
    candidates: Tensor
    tokens: Tensor
    token_mask: Tensor


class SuccessorFrameEncoder(nn.Module):
    r"""Eq. 4–5 over each successor's scene as the successor sees it.

    For successor ``i`` with candidates ``p ∈ N(i)``, every observed position is expressed in ``i``'s
    frame (origin: ``i``'s last valid position; ``+x``: ``i``'s heading from its last observed
    displacement, no rotation when static) and divided by ``scale``. Then, per observed step ``t``:

    .. math::
        h^o_t = \mathrm{GRU}(\mathrm{MLP}([\tilde x^o_t, m^o_t]))                 \qquad \text{(Eq. 4)}

        h^o_t \leftarrow h^o_t + \mathrm{SelfAtt}(\{h^i_t\} \cup \{h^p_t\}_{p \in N(i)})  \qquad \text{(Eq. 5)}

    where ``m^o_t`` is 1 at an observed step and 0 (with ``x̃ = 0``) at a missing one, and the
    self-attention runs over the successor and its candidates at the same step (a candidate not
    observed at ``t`` is no key there; the successor always is, so no row is empty). ``h^i`` and
    ``h^p`` are the states at the last observed step, and the successor's per-step states are the
    tokens of Eq. 1. A candidate is encoded once per successor that sees it (``E`` sequences), since
    its frame is that successor's.

    Cost: ``S + E`` GRU sequences of ``T_h`` steps and one attention over ``[S, T_h, 1 + W]`` tokens
    (``W`` = the most candidates of any successor).

    ``packed=True`` (opt-in, :attr:`PnSConfig.packed_encoder_attention`; off by default) computes the same
    maths with less work: Eq. 5's output is read only at the successor's cells (every step: the tokens) and
    at each pair's last observed step, so only those ``S·T_h + E`` queries are formed, the keys and values
    are projected once per state (``(S + E)·T_h`` rows, not the padded ``S·T_h·(1 + W)``), and the output
    projection and the LayerNorm run on the read cells only. Other GEMM shapes and reduction orders: the
    results agree to float rounding, not bit for bit, so the run records are not carried over to it.

    Args:
        dim: output width ``D`` (the backbone's, so the tracer and the decoder widths match).
        num_heads: heads of the self-attention (the paper: one).
        scale: metres per input unit (10).
        dropout: dropout in the input MLP.
        packed: the packed attention above.
    """

    def __init__(self, dim: int, num_heads: int = 1, scale: float = 10.0, dropout: float = 0.0,
                 packed: bool = False) -> None:
        super().__init__()
        if dim % num_heads:
            raise InputError(f"SuccessorFrameEncoder: dim {dim} must be divisible by num_heads {num_heads}")
        self.dim, self.scale, self.num_heads, self.packed = dim, scale, num_heads, packed
        self.embed = mlp(3, dim, dim, dropout)
        self.gru = nn.GRU(dim, dim, batch_first=True)
        self.attend = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_mlp(self.embed)
        self.gru.reset_parameters()
        self.attend._reset_parameters()
        self.norm.reset_parameters()

    def _sequences(self, trace: Tensor, mask: Tensor) -> Tensor:
        """``[R, T, 2]`` (successor frame, metres), ``[R, T]`` → per-step GRU states ``[R, T, D]``."""
        x = torch.where(mask[..., None], trace / self.scale, torch.zeros_like(trace))
        feats = torch.cat([x, mask[..., None].to(trace.dtype)], dim=-1)
        out, _ = self.gru(self.embed(feats))
        return out

    def forward(self, edges: CandidateEdges, successor_trace: Tensor, candidate_trace: Tensor,
                successor_trace_mask: Tensor | None = None,
                candidate_trace_mask: Tensor | None = None,
                layout: SegmentLayout | None = None) -> SuccessorFrameEncoding:
        """Encode every successor and every (successor, candidate) pair.

        Args:
            edges: the pairs (``E``), over ``S`` successors and ``C`` candidates.
            successor_trace: ``[S, T_h, 2]`` observed positions (last step = now).
            candidate_trace: ``[C, T_h', 2]`` same frame; both horizons end at the current step (a shorter
                one is padded at its start with unobserved steps, since Eq. 5 attends across agents step
                by step).
            successor_trace_mask, candidate_trace_mask: bool masks or ``None`` (all observed).
            layout: the :class:`~pns_plugin.core.segment.SegmentLayout` of ``edges.successor_index``
                (optional; built when not given).

        Returns:
            :class:`SuccessorFrameEncoding` (its ``tokens`` span ``max(T_h, T_h')`` steps).
        """
        device = successor_trace.device
        s_mask = successor_trace_mask if successor_trace_mask is not None else torch.ones(
            successor_trace.shape[:2], dtype=torch.bool, device=device)
        c_mask = candidate_trace_mask if candidate_trace_mask is not None else torch.ones(
            candidate_trace.shape[:2], dtype=torch.bool, device=device)
        # both horizons end now: the shorter one is padded at its start with unobserved steps
        t_h = max(successor_trace.shape[1], candidate_trace.shape[1])
        successor_trace, s_mask = _left_pad(successor_trace, s_mask.bool(), t_h)
        candidate_trace, c_mask = _left_pad(candidate_trace, c_mask.bool(), t_h)
        s = successor_trace.shape[0]
        origin = torch.nan_to_num(last_valid(successor_trace, s_mask), nan=0.0)  # [S, 2] (never observed: 0)
        heading = torch.nan_to_num(heading_from_trace(successor_trace, s_mask), nan=0.0)  # [S]
        succ, cand = edges.successor_index, edges.candidate_index
        own = to_successor_frame(successor_trace, origin, heading)
        seen = to_successor_frame(candidate_trace[cand], origin[succ], heading[succ])  # [E, T_h, 2]
        e_mask = c_mask[cand]
        states = self._sequences(torch.cat([own, seen]), torch.cat([s_mask, e_mask]))  # [S + E, T_h, D]
        h_succ, h_edge = states[:s], states[s:]
        # Eq. 5, per step, over {successor} ∪ candidates: a dense [S, T_h, 1 + W] view of the pairs, laid out
        # step-major from the start, so the attention's [S·T_h, 1 + W, D] groups are a view (no permuted copy)
        layout = layout if layout is not None else SegmentLayout(succ, s)
        width = int(layout.width)
        rows = torch.arange(s, device=device)
        last_s = _last_index(s_mask)
        last_e = _last_index(e_mask)
        if self.packed:
            tokens, candidates = self._packed_attention(h_succ, h_edge, e_mask, succ, layout, width, last_e)
            return SuccessorFrameEncoding(tokens[rows, last_s], candidates, tokens, s_mask)
        cells = h_succ.new_zeros(s, t_h, 1 + width, self.dim)
        valid = torch.zeros(s, t_h, 1 + width, dtype=torch.bool, device=device)
        cells[:, :, 0] = h_succ
        valid[:, :, 0] = True  # the successor is always a key: no row is empty
        slot = None
        if edges.num_edges:
            slot = layout.slot
            cells[succ, :, 1 + slot] = h_edge  # [E, T_h, D] into (successor, all steps, its slot)
            valid[succ, :, 1 + slot] = e_mask
        group = cells.view(s * t_h, 1 + width, self.dim)
        keep = valid.view(s * t_h, 1 + width)
        att, _ = self.attend(group, group, group, key_padding_mask=~keep, need_weights=False)
        group = self.norm(group + att)  # h + SelfAtt(h), normalised so the tracer sees unit-scale inputs
        group = group.view(s, t_h, 1 + width, self.dim)
        tokens = group[:, :, 0]  # [S, T_h, D]
        successor = tokens[rows, last_s]
        # each pair's state at its candidate's last observed step, read directly (no [E, T_h, D] gather)
        candidates = group[succ, last_e, 1 + slot] if slot is not None else h_edge.new_zeros(0, self.dim)
        return SuccessorFrameEncoding(successor, candidates, tokens, s_mask)

    def _packed_attention(self, h_succ: Tensor, h_edge: Tensor, e_mask: Tensor, succ: Tensor,
                          layout: SegmentLayout, width: int, last_e: Tensor) -> tuple[Tensor, Tensor]:
        """Eq. 5 at the read cells only (``packed=True``): ``h_succ [S, T_h, D]``, ``h_edge [E, T_h, D]`` →
        ``(tokens [S, T_h, D], candidates [E, D])``, the same maths as the dense form (same parameters)."""
        s, t_h, d = h_succ.shape
        heads, hd = self.num_heads, d // self.num_heads
        w_q, w_kv = self.attend.in_proj_weight[:d], self.attend.in_proj_weight[d:]
        b_q, b_kv = self.attend.in_proj_bias[:d], self.attend.in_proj_bias[d:]
        kv = h_succ.new_zeros(s, t_h, 1 + width, 2 * d)  # keys and values of every state, padded per group
        keep = torch.zeros(s, t_h, 1 + width, dtype=torch.bool, device=h_succ.device)
        kv[:, :, 0] = F.linear(h_succ, w_kv, b_kv)
        keep[:, :, 0] = True
        if h_edge.shape[0]:
            slot = layout.slot
            kv[succ, :, 1 + slot] = F.linear(h_edge, w_kv, b_kv)
            keep[succ, :, 1 + slot] = e_mask

        def attend(q: Tensor, cells: Tensor, mask: Tensor) -> Tensor:
            """``q [G, L, D]`` over the keys / values ``cells [G, 1 + W, 2D]`` with ``mask [G, 1 + W]``."""
            g, n = q.shape[0], cells.shape[1]
            k, v = cells.view(g, n, 2, heads, hd).permute(2, 0, 3, 1, 4)  # [G, H, 1 + W, hd] each
            out = F.scaled_dot_product_attention(q.view(g, -1, heads, hd).transpose(1, 2), k, v,
                                                 attn_mask=mask[:, None, None, :])
            return out.transpose(1, 2).reshape(g, -1, d)

        # the successor's query at every step, over its own group
        q_succ = F.linear(h_succ, w_q, b_q).reshape(s * t_h, 1, d)
        att = attend(q_succ, kv.view(s * t_h, 1 + width, 2 * d), keep.view(s * t_h, 1 + width))
        tokens = self.norm(h_succ + self.attend.out_proj(att.view(s, t_h, d)))
        e = h_edge.shape[0]
        if not e:
            return tokens, h_edge.new_zeros(0, d)
        idx = torch.arange(e, device=h_edge.device)
        h_last = h_edge[idx, last_e]  # [E, D] each pair's state at its last observed step
        q_edge = F.linear(h_last, w_q, b_q)
        now = last_e == t_h - 1  # most pairs: observed at the current step, one dense query layout per successor
        out = h_last.new_zeros(e, d)
        if bool(now.any()):
            dense_q = h_last.new_zeros(s, width, d)
            dense_q[succ[now], layout.slot[now]] = q_edge[now]
            att_now = attend(dense_q, kv[:, t_h - 1], keep[:, t_h - 1])  # [S, W, D]
            out = out.index_put((idx[now],), att_now[succ[now], layout.slot[now]])
        early = ~now
        if bool(early.any()):  # the few pairs last seen earlier: their group's keys gathered per pair
            cells, mask = kv[succ[early], last_e[early]], keep[succ[early], last_e[early]]
            out = out.index_put((idx[early],), attend(q_edge[early][:, None], cells, mask)[:, 0])
        return tokens, self.norm(h_last + self.attend.out_proj(out))

    def extra_repr(self) -> str:
        return f"dim={self.dim}, scale={self.scale}" + (", packed=True" if self.packed else "")


def _left_pad(trace: Tensor, mask: Tensor, steps: int) -> tuple[Tensor, Tensor]:
    """``trace [R, T, 2]`` and ``mask [R, T]`` padded at the start to ``steps`` (unobserved, zeros)."""
    missing = steps - trace.shape[1]
    if missing <= 0:
        return trace, mask
    return (torch.cat([trace.new_zeros(trace.shape[0], missing, 2), trace], dim=1),
            torch.cat([mask.new_zeros(mask.shape[0], missing), mask], dim=1))


def _last_index(mask: Tensor) -> Tensor:
    """``[R]`` the last ``True`` step of each row of ``mask [R, T]`` (the last step when none is)."""
    t = mask.shape[1]
    steps = torch.arange(t, device=mask.device).expand_as(mask)
    last = torch.where(mask, steps, torch.full_like(steps, -1)).amax(dim=1)
    return torch.where(last >= 0, last, torch.full_like(last, t - 1))
