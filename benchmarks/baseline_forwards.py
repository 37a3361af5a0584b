"""Frozen copies of the backbones' forwards as they were before issue 12's fast training paths (33b4850).

``install_frozen()`` puts them back on the classes for the duration of a ``with`` block. The equivalence
tests (``tests/test_training_equivalence.py``) use them to compare the current code with the old maths on
the same model and batch, and :mod:`benchmarks.training_throughput` to time the "before" step in the same
process as the new one (everything else, the PnS core and the trainer included, is the current code).
Nothing here may change: it is the reference.
"""

from __future__ import annotations

import contextlib
from typing import Any

import pns_backbones.laformer.refinement as laformer_refinement
import torch
import torch.nn.functional as F
from pns_backbones.common import mdn_loss
from pns_backbones.gatraj.decoder import LaplaceMDNDecoder
from pns_backbones.gatraj.model import GATraj
from pns_backbones.laformer.decoder import DecoderOutput, LaplaceGRUDecoder
from pns_backbones.laformer.encoder import AgentSubgraph
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

__all__ = ["gatraj_forward", "gatraj_decoder_forward", "laformer_decoder_forward", "masked_gru",
           "subgraph_forward", "install_frozen"]


def gatraj_decoder_forward(self: LaplaceMDNDecoder, h: Tensor, c: Tensor, x_encoded: Tensor,
                           **_: Any) -> tuple[Tensor, Tensor, Tensor]:
    n, m, d, t = h.shape[0], self.num_modes, self.hidden_dim, self.pred_len
    mode = self.mode_proj(x_encoded).view(n, m, d)  # [N, M, D]
    pi = self.pi(torch.cat([h[:, None].expand(n, m, d), mode], dim=-1)).squeeze(-1)  # [N, M]
    steps = mode.reshape(n * m, 1, d).expand(n * m, t, d).contiguous()
    h0 = h.repeat_interleave(m, dim=0)[None]
    c0 = c.repeat_interleave(m, dim=0)[None]
    out, _ = self.lstm(steps, (h0.contiguous(), c0.contiguous()))  # [N*M, T_f, D]
    loc = self.loc(out).view(n, m, t, 2)
    scale = (F.elu(self.scale(out), alpha=1.0) + 1.0 + self.min_scale).view(n, m, t, 2)
    return loc, scale, pi


def gatraj_forward(self: GATraj, batch) -> dict[str, Any]:
    has_future = batch.pred_len > 0
    current = batch.current
    local = batch.positions - current[:, None]
    obs = local[:, : self.obs_len]
    velocity = obs[:, 1:] - obs[:, :-1]
    edge_index = self.graph(current, batch.batch)
    _, h, c, x_encoded = self.encoder(velocity)
    h, c = self.interaction(h, c, current, edge_index, batch.batch, batch.num_scenes)
    loc, scale, pi = _as_triple(self.decoder(h, c, x_encoded))
    target = local[:, self.obs_len :] if has_future else None
    out: dict[str, Any] = {
        "loc": loc, "scale": scale, "pi": pi, "target": target, "target_mask": None, "scene": batch.batch,
    }
    if has_future:
        out.update(mdn_loss(loc, scale, pi, target, None, step_reduction="mean"))
    return out


def _as_triple(out: Any) -> tuple[Tensor, Tensor, Tensor]:
    if isinstance(out, tuple) and len(out) == 3 and not hasattr(out, "_fields"):
        return out
    return out.loc, out.scale, out.pi


def laformer_decoder_forward(self: LaplaceGRUDecoder, local_embed: Tensor, global_embed: Tensor,
                             lane_embed: Tensor | None = None, **_: Any) -> DecoderOutput:
    context = global_embed if lane_embed is None else torch.cat([global_embed, lane_embed], dim=-1)
    b, d, f, t = local_embed.shape[0], self.hidden_dim, self.num_modes, self.pred_len
    modes = self.mode_proj(context).view(b, f, d)
    pi = self.pi_head(torch.cat([local_embed[:, None].expand(b, f, d), modes], dim=-1)).squeeze(-1)
    mode_input = self.noise_proj(torch.cat([modes, self.noise(b, modes)], dim=-1))
    steps = mode_input.reshape(b * f, 1, d).expand(b * f, t, d)
    h0 = local_embed[:, None].expand(b, f, d).reshape(1, b * f, d).contiguous()
    hidden, _ = self.gru(steps, h0)
    hidden = hidden.reshape(b, f, t, d)
    loc = self.loc_head(hidden)
    scale = F.elu(self.scale_head(hidden)) + 1.0 + 1e-3
    return DecoderOutput(loc, scale, pi, hidden, mode_input)


def masked_gru(gru: nn.GRU, x: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    n, t, _ = x.shape
    hidden = gru.hidden_size
    if n == 0 or t == 0:
        return x.new_zeros(n, t, hidden), x.new_zeros(n, hidden)
    lengths = mask.sum(dim=1)
    order = torch.sort((~mask).to(torch.uint8), dim=1, stable=True).indices
    compact = torch.gather(x, 1, order.unsqueeze(-1).expand_as(x))
    packed = pack_padded_sequence(compact, lengths.clamp(min=1).cpu(), batch_first=True, enforce_sorted=False)
    out, h_n = gru(packed)
    out, _ = pad_packed_sequence(out, batch_first=True, total_length=t)
    keep = torch.arange(t, device=x.device)[None, :] < lengths[:, None]
    out = torch.where(keep.unsqueeze(-1), out, torch.zeros_like(out))
    outputs = torch.zeros_like(out).scatter(1, order.unsqueeze(-1).expand_as(out), out)
    last = torch.where((lengths > 0).unsqueeze(-1), h_n[-1], torch.zeros_like(h_n[-1]))
    return outputs, last


def subgraph_forward(self: AgentSubgraph, x: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    h = self.input_mlp(x)
    h = h + self.point_mlp(h) if self.residual else self.point_mlp(h)
    steps, last = masked_gru(self.gru, h, mask)
    return last, steps


@contextlib.contextmanager
def install_frozen(gatraj: bool = True, laformer: bool = True):
    """Put the frozen forwards on the classes for the duration of the block (attached models included:
    the attach wrappers call the class's ``forward``)."""
    saved = []
    if gatraj:
        saved += [(GATraj, GATraj.forward), (LaplaceMDNDecoder, LaplaceMDNDecoder.forward)]
        GATraj.forward, LaplaceMDNDecoder.forward = gatraj_forward, gatraj_decoder_forward
    refinement_gru = laformer_refinement.masked_gru
    if laformer:
        saved += [(LaplaceGRUDecoder, LaplaceGRUDecoder.forward), (AgentSubgraph, AgentSubgraph.forward)]
        LaplaceGRUDecoder.forward, AgentSubgraph.forward = laformer_decoder_forward, subgraph_forward
        laformer_refinement.masked_gru = masked_gru
    try:
        yield
    finally:
        for cls, fn in saved:
            cls.forward = fn
        laformer_refinement.masked_gru = refinement_gru
