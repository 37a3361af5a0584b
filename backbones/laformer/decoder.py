"""LAformer's Laplace mixture decoder: mode embeddings, mode logits, per-mode noise, a GRU unrolled over T_f.

Official ``GRUDecoder`` (``research/laformer.md`` §2.5). With ``F`` modes, width ``D`` and context
``c = g`` (map-free) or ``c = cat[g, g_att]`` (+HD, width 2D):

1. mode embeddings ``E = ReLU(LN(Linear(in → F·D)(c)))`` reshaped to ``[B, F, D]`` (the LayerNorm runs
   over all ``F·D`` features, as in the official checkpoint);
2. mode logits ``π = MLP(cat[l, E_f])`` with ``2D → D → D → 1`` (``l`` = the target's local embedding);
3. per-mode noise ``z ∈ R²``: ``E' = ReLU(LN(Linear(D + 2 → D)(cat[E, z])))``;
4. a 1-layer ``GRU(D, D)`` with initial state ``l`` and the constant input ``E'`` for ``T_f`` steps (its input
   projection computed once, :func:`pns_backbones.common.recurrent.gru_recurrence`);
5. ``loc = Linear-LN-ReLU-Linear(D → 2)`` (**absolute** positions in the target frame, not offsets) and
   ``scale = ELU(Linear-LN-ReLU-Linear(D → 2)) + 1 + 1e-3`` (per-axis Laplace ``b``).

**Noise at evaluation.** The official code samples ``z ~ N(0, I₂)`` afresh on every call, evaluation
included, so its predictions are random unless seeded globally. Here ``z`` is drawn freshly (from the
global torch RNG) only in training mode; in eval mode it is a fixed ``[F, 2]`` draw from
``torch.Generator().manual_seed(noise_seed)`` (buffer ``eval_noise``, not saved in the state dict, so it is
a function of the seed alone), or zeros with ``eval_noise="zeros"``. Evaluation is therefore
deterministic and independent of the batch.

The decoder is its own submodule with explicit arguments so that PnS can replace the target's global
embedding ``g`` at its input (``decoder(local_embed, global_embed, lane_embed)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from pns_backbones.common import MLP, init_weights
from pns_backbones.common.recurrent import gru_input_gates, gru_recurrence
from torch import Tensor, nn

from pns_plugin.core.errors import InputError

__all__ = ["DecoderOutput", "LaplaceGRUDecoder"]


@dataclass
class DecoderOutput:
    """What :class:`LaplaceGRUDecoder` returns.

    Attributes:
        loc: ``[B, F, T_f, 2]`` Laplace locations (target frame, metres).
        scale: ``[B, F, T_f, 2]`` Laplace scales (> 0).
        pi: ``[B, F]`` mode logits.
        hidden: ``[B, F, T_f, D]`` GRU outputs (input of the optional refinement).
        mode_input: ``[B, F, D]`` ``E'``, the GRU input (input of the optional refinement).
    """

    loc: Tensor
    scale: Tensor
    pi: Tensor
    hidden: Tensor
    mode_input: Tensor


class LaplaceGRUDecoder(nn.Module):
    """Multimodal Laplace decoder of LAformer (see the module docstring).

    Args:
        hidden_dim: ``D``.
        num_modes: ``F``.
        pred_len: ``T_f``.
        context_dim: width of ``c`` (``D`` map-free, ``2D`` with the lane-aware module).
        noise_dim: width of ``z`` (2).
        eval_noise: ``"fixed"`` (seeded draw) or ``"zeros"``.
        noise_seed: seed of the fixed evaluation noise.
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        num_modes: int = 5,
        pred_len: int = 12,
        context_dim: int | None = None,
        noise_dim: int = 2,
        eval_noise: str = "fixed",
        noise_seed: int = 0,
    ) -> None:
        super().__init__()
        if eval_noise not in ("fixed", "zeros"):
            raise InputError(f"LaplaceGRUDecoder: eval_noise must be 'fixed' or 'zeros', got {eval_noise!r}")
        self.hidden_dim, self.num_modes, self.pred_len = hidden_dim, num_modes, pred_len
        self.context_dim = context_dim or hidden_dim
        self.noise_dim, self.eval_noise_kind, self.noise_seed = noise_dim, eval_noise, noise_seed
        d = hidden_dim
        self.mode_proj = nn.Sequential(
            nn.Linear(self.context_dim, num_modes * d), nn.LayerNorm(num_modes * d), nn.ReLU(inplace=True)
        )
        self.pi_head = nn.Sequential(
            nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
            nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
            nn.Linear(d, 1),
        )
        self.noise_proj = MLP(d + noise_dim, d)
        self.gru = nn.GRU(d, d, 1, batch_first=True)
        self.loc_head = MLP(d, 2, hidden_dim=d)
        self.scale_head = MLP(d, 2, hidden_dim=d)
        self.register_buffer("eval_noise", self._fixed_noise(), persistent=False)
        self.reset_parameters()

    def _fixed_noise(self) -> Tensor:
        if self.eval_noise_kind == "zeros":
            return torch.zeros(self.num_modes, self.noise_dim)
        gen = torch.Generator().manual_seed(self.noise_seed)
        return torch.randn(self.num_modes, self.noise_dim, generator=gen)

    def reset_parameters(self) -> None:
        self.mode_proj.apply(init_weights)
        self.pi_head.apply(init_weights)
        self.noise_proj.reset_parameters()
        init_weights(self.gru)
        self.loc_head.reset_parameters()
        self.scale_head.reset_parameters()

    def noise(self, batch_size: int, like: Tensor) -> Tensor:
        """``[B, F, noise_dim]``: fresh ``N(0, I)`` in training, the fixed draw in eval mode."""
        if self.training:
            return torch.randn(batch_size, self.num_modes, self.noise_dim, device=like.device, dtype=like.dtype)
        return self.eval_noise.to(like.dtype).expand(batch_size, self.num_modes, self.noise_dim)

    def forward(self, local_embed: Tensor, global_embed: Tensor, lane_embed: Tensor | None = None,
                step_input: Tensor | None = None) -> DecoderOutput:
        """Decode the target's future.

        Args:
            local_embed: ``[B, D]`` target after the encoder (``l``: GRU initial state, π-head input).
            global_embed: ``[B, D]`` target after the global graph (``g``; PnS replaces it).
            lane_embed: ``[B, D]`` ``g_att`` of the lane-aware module, or ``None`` (map-free).
            step_input: ``[B, T_f, D]`` optional, added to the GRU's input at each step (``E' + u_t`` for
                every mode; the paper form of PnS feeds ``u_t = MLP([h^i ; X^K_t])`` here).

        Returns:
            :class:`DecoderOutput`.
        """
        context = global_embed if lane_embed is None else torch.cat([global_embed, lane_embed], dim=-1)
        if context.shape[-1] != self.context_dim:
            raise InputError(
                f"LaplaceGRUDecoder: context width {context.shape[-1]} != context_dim {self.context_dim} "
                "(map-free: global_embed only; +HD: global_embed and lane_embed)"
            )
        b, d, f, t = local_embed.shape[0], self.hidden_dim, self.num_modes, self.pred_len
        modes = self.mode_proj(context).view(b, f, d)  # [B, F, D]
        pi = self.pi_head(torch.cat([local_embed[:, None].expand(b, f, d), modes], dim=-1)).squeeze(-1)
        mode_input = self.noise_proj(torch.cat([modes, self.noise(b, modes)], dim=-1))  # [B, F, D]
        # the GRU's input is constant over the steps: project it once (recurrent.gru_recurrence)
        gates = gru_input_gates(self.gru, mode_input.reshape(b * f, d))  # [B·F, 3D]
        if step_input is not None:
            if tuple(step_input.shape) != (b, t, d):
                raise InputError(f"LaplaceGRUDecoder: step_input must be [B, T_f, D] = [{b}, {t}, {d}], "
                                 f"got {list(step_input.shape)}")
            per_step = F.linear(step_input, self.gru.weight_ih_l0).transpose(0, 1)  # [T_f, B, 3D] (no bias)
            gates = (gates.view(1, b, f, 3 * d) + per_step[:, :, None]).reshape(t, b * f, 3 * d)
        h0 = local_embed[:, None].expand(b, f, d).reshape(b * f, d)
        hidden = gru_recurrence(gates, h0, self.gru.weight_hh_l0, self.gru.bias_hh_l0, t)  # [T_f, B·F, D]
        hidden = hidden.transpose(0, 1).reshape(b, f, t, d)
        loc = self.loc_head(hidden)
        scale = F.elu(self.scale_head(hidden)) + 1.0 + 1e-3
        return DecoderOutput(loc, scale, pi, hidden, mode_input)

    def extra_repr(self) -> str:
        return (
            f"hidden_dim={self.hidden_dim}, modes={self.num_modes}, steps={self.pred_len}, "
            f"context_dim={self.context_dim}, eval_noise={self.eval_noise_kind!r}"
        )
