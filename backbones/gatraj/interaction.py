"""GATraj's interaction module: SR-LSTM-style state refinement by gated attention over the scene graph."""

from __future__ import annotations

import torch
from pns_backbones.common import MLP
from pns_backbones.common.neighbors import box_graph
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import scatter, softmax

from pns_plugin.core.errors import InputError

__all__ = ["SceneGraph", "StateRefinementLayer", "GATrajInteraction", "published_softmax"]

#: The official code's fill value for masked attention logits (``Pos[Pos == 0] = -10000``).
PUBLISHED_MASK_LOGIT = -10000.0
#: Without autograd (inference), messages are computed this many edges at a time (bounded memory).
EDGE_CHUNK = 1 << 17


class SceneGraph(nn.Module):
    """GATraj's neighbour graph at the last observed step: an inclusive L∞ box, within each scene.

    A parameter-free module (rather than a function call inside ``GATraj.forward``) so that the
    graph of a forward pass can be observed from outside, e.g. by the PnS adapter.

    Args:
        half_width: half the side of the square neighbourhood in metres (``neighbor_thred``, 10).

    Shapes:
        ``pos [N, 2]`` absolute positions, ``batch [N]`` scene index → ``edge_index [2, E]``
        (``[0]`` = neighbour ``j``, ``[1]`` = receiver ``i``; no self loops).
    """

    def __init__(self, half_width: float = 10.0) -> None:
        super().__init__()
        self.half_width = float(half_width)

    def forward(self, pos: Tensor, batch: Tensor) -> Tensor:
        return box_graph(pos, batch, self.half_width, loop=False)

    def extra_repr(self) -> str:
        return f"half_width={self.half_width}"


def published_softmax(logits: Tensor, index: Tensor, num_nodes: int, scene_size: Tensor) -> Tensor:
    """The official GATraj attention normalisation, evaluated on the edges only.

    The official code scores all ``N_scene`` agents of the scene for each receiver ``i``, multiplies
    the logits by the neighbour mask, replaces every entry equal to 0 by ``-10000`` and takes a
    softmax over the ``N_scene`` entries. Here the ``N_scene − deg(i)`` non-neighbour entries (the
    receiver itself included) are counted rather than materialised, so the cost stays ``O(E)``.

    Because the official ``WAr`` ends in a LayerNorm over a single feature, every logit equals
    ``ReLU(LN.bias) = 0``, so the result is exactly ``1 / N_scene`` on every edge.

    Args:
        logits: ``[E]`` attention logits of the edges.
        index: ``[E]`` receiver of each edge.
        num_nodes: ``N``.
        scene_size: ``[N]`` number of agents in each receiver's scene.

    Returns:
        ``[E]`` attention weights.
    """
    logits = torch.where(logits == 0, torch.full_like(logits, PUBLISHED_MASK_LOGIT), logits)
    degree = scatter(torch.ones_like(logits), index, 0, dim_size=num_nodes, reduce="sum")
    pad = (scene_size.to(logits.dtype) - degree).clamp(min=0)  # entries at -10000 (self, non-neighbours)
    top = scatter(logits.detach(), index, 0, dim_size=num_nodes, reduce="max")
    top = torch.where(pad > 0, top.clamp(min=PUBLISHED_MASK_LOGIT), top)
    weight = torch.exp(logits - top[index])
    denom = scatter(weight, index, 0, dim_size=num_nodes, reduce="sum") + pad * torch.exp(PUBLISHED_MASK_LOGIT - top)
    return weight / denom[index]


class StateRefinementLayer(MessagePassing):
    r"""One pass of GATraj's state refinement (``Global_interaction``) as a PyG message passing layer.

    For the edge ``j → i`` with ``r_ij = pos_i − pos_j`` (metres, last observed step)::

        z_ij   = [relative(r_ij), h_i, h_j]                 relative = MLP(2 → D)
        g_ij   = sigmoid(gate(z_ij))                        gate     = MLP(3D → D)
        a_ij   = attention over the neighbours of i of logit(z_ij)
        m_i    = Σ_j a_ij · g_ij ⊙ h_j
        C_i    = update(m_i) + c_i                          update   = MLP(D → D)
        h_i'   = h_i + tanh(C_i),   c_i' = C_i

    (``MLP`` = Linear → LayerNorm → ReLU; the official names are ``relativeLayer``, ``ngate``, ``WAr``
    and ``weight``.)

    Two behaviours, chosen by ``published_attention``:

    * ``False`` (default, a fix): ``logit = Linear(3D → 1)`` without the official LayerNorm/ReLU
      (a LayerNorm over a single feature is constant, which kills the attention), and
      ``a_ij = softmax_j(logit_ij)`` over i's actual neighbours (:func:`torch_geometric.utils.softmax`).
      The update is applied to every agent; an agent without neighbours gets ``m_i = 0``. The layer
      has 2 parameters fewer than the official one (17,281 instead of 17,283 at ``D = 64``).
    * ``True`` (the published model, bit-for-bit in behaviour): ``logit = MLP(3D → 1)`` exactly as the
      official ``WAr`` (LayerNorm over one feature, so the logit is the constant ``ReLU(LN.bias) = 0``
      and its parameters never receive a non-zero gradient), normalised by :func:`published_softmax`,
      i.e. ``a_ij = 1 / N_scene``: the gated sum is divided by the number of agents in the scene,
      not by i's degree. Agents of scenes without any edge (1-agent scenes included) are left
      unchanged (``h, c`` as given); an agent without neighbours in a scene that has edges still
      gets ``h + tanh(update(0) + c)`` (a constant MLP output), as in the official code.

    Initialisation: PyTorch defaults (as in the official ``basemodel``).

    Memory: without autograd (inference) and with more than :data:`EDGE_CHUNK` edges the messages are
    computed chunk by chunk, the chunks cut between receivers (same result; bounded ``[E, 3D]``
    temporaries for crowds of thousands of agents).

    Args:
        hidden_dim: width ``D``.
        published_attention: reproduce the published (degenerate) attention, see above.

    Shapes:
        ``h, c [N, D]``, ``pos [N, 2]``, ``edge_index [2, E]``, ``scene_size [N]`` (required with
        ``published_attention``), ``active [N]`` bool (agents allowed to change, optional) →
        ``h', c' [N, D]`` (and ``attention [E]`` when asked).
    """

    def __init__(self, hidden_dim: int = 64, published_attention: bool = False) -> None:
        super().__init__(aggr="sum", node_dim=0)
        self.hidden_dim = hidden_dim
        self.published_attention = published_attention
        self.relative = MLP(2, hidden_dim)
        self.gate = MLP(3 * hidden_dim, hidden_dim)
        self.attention: nn.Module = MLP(3 * hidden_dim, 1) if published_attention else nn.Linear(3 * hidden_dim, 1)
        self.update_mlp = MLP(hidden_dim, hidden_dim)
        self._alpha: Tensor | None = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PyTorch default initialisation (the official interaction keeps it)."""
        for module in self.modules():
            if isinstance(module, (nn.Linear, nn.LayerNorm)):
                module.reset_parameters()

    def forward(
        self,
        h: Tensor,
        c: Tensor,
        pos: Tensor,
        edge_index: Tensor,
        scene_size: Tensor | None = None,
        active: Tensor | None = None,
        return_attention: bool = False,
    ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, Tensor]:
        if self.published_attention and scene_size is None:
            raise InputError("StateRefinementLayer(published_attention=True) needs scene_size [N]")
        if scene_size is None:
            scene_size = h.new_zeros(h.shape[0])
        weight = self.gate.net[0].weight
        tracked = torch.is_grad_enabled() and (h.requires_grad or c.requires_grad or weight.requires_grad)
        if not tracked and edge_index.shape[1] > EDGE_CHUNK:
            message_sum, alpha = self._chunked_messages(h, pos, edge_index, scene_size)
        else:
            message_sum = self.propagate(edge_index, h=h, pos=pos, scene_size=scene_size)
            alpha, self._alpha = self._alpha, None
        new_c = self.update_mlp(message_sum) + c
        new_h = h + torch.tanh(new_c)
        if active is not None:
            keep = active[:, None]
            new_h, new_c = torch.where(keep, new_h, h), torch.where(keep, new_c, c)
        if return_attention:
            return new_h, new_c, alpha
        return new_h, new_c

    def _chunked_messages(self, h: Tensor, pos: Tensor, edge_index: Tensor,
                          scene_size: Tensor) -> tuple[Tensor, Tensor]:
        """``Σ_j a_ij g_ij ⊙ h_j [N, D]`` and ``a [E]`` without autograd, :data:`EDGE_CHUNK` edges at a time.

        The chunks are cut between receivers (edges grouped by receiver, a stable sort when the edge
        list is not already in receiver order), so each receiver's attention is normalised over all of
        its neighbours exactly as in one pass; only the temporary per-edge tensors (``[E, 3D]`` and
        friends, gigabytes for a 10,000-agent crowd) are bounded.
        """
        receiver = edge_index[1]
        order = None
        if bool((receiver[1:] < receiver[:-1]).any()):
            order = torch.argsort(receiver, stable=True)
            edge_index, receiver = edge_index[:, order], receiver[order]
        e = receiver.numel()
        # cut points: the first edge of a receiver at or after every multiple of EDGE_CHUNK
        starts = torch.searchsorted(receiver, receiver[torch.arange(0, e, EDGE_CHUNK, device=receiver.device)])
        cuts = sorted(set(starts.tolist()) | {e})
        message_sum = h.new_zeros(h.shape)
        alphas = []
        for e0, e1 in zip(cuts[:-1], cuts[1:]):
            message_sum += self.propagate(edge_index[:, e0:e1], h=h, pos=pos, scene_size=scene_size, size=None)
            alphas.append(self._alpha)
            self._alpha = None
        alpha = torch.cat(alphas) if alphas else h.new_zeros(0)
        if order is not None:
            alpha = torch.empty_like(alpha).index_copy_(0, order, alpha)
        return message_sum, alpha

    def message(
        self, h_i: Tensor, h_j: Tensor, pos_i: Tensor, pos_j: Tensor, scene_size_i: Tensor, index: Tensor,
        ptr: Tensor | None, size_i: int | None,
    ) -> Tensor:
        z = torch.cat([self.relative(pos_i - pos_j), h_i, h_j], dim=-1)
        gate = torch.sigmoid(self.gate(z))
        logit = self.attention(z).squeeze(-1)
        num_nodes = size_i if size_i is not None else h_i.shape[0]
        if self.published_attention:
            scene_size = scatter(scene_size_i, index, 0, dim_size=num_nodes, reduce="max")
            alpha = published_softmax(logit, index, num_nodes, scene_size)
        else:
            alpha = softmax(logit, index, ptr, num_nodes)
        self._alpha = alpha
        return alpha[:, None] * gate * h_j

    def extra_repr(self) -> str:
        return f"hidden_dim={self.hidden_dim}, published_attention={self.published_attention}"


class GATrajInteraction(nn.Module):
    """``pass_time`` state-refinement passes with separate weights over one scene graph.

    Args:
        hidden_dim: width ``D``.
        pass_time: number of passes (2).
        published_attention: see :class:`StateRefinementLayer`; in this mode, scenes without any
            edge (in particular 1-agent scenes) skip the module entirely, as in the official code.

    Shapes:
        ``h, c [N, D]`` (the temporal encoder's LSTM state), ``pos [N, 2]`` absolute positions at
        the last observed step, ``edge_index [2, E]``, ``batch [N]``, ``num_scenes`` → refined
        ``h, c [N, D]``.
    """

    def __init__(self, hidden_dim: int = 64, pass_time: int = 2, published_attention: bool = False) -> None:
        super().__init__()
        self.published_attention = published_attention
        self.layers = nn.ModuleList(
            [StateRefinementLayer(hidden_dim, published_attention) for _ in range(pass_time)]
        )

    def reset_parameters(self) -> None:
        for layer in self.layers:
            layer.reset_parameters()

    def forward(
        self,
        h: Tensor,
        c: Tensor,
        pos: Tensor,
        edge_index: Tensor,
        batch: Tensor,
        num_scenes: int | None = None,
        return_attention: bool = False,
    ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, list[Tensor]]:
        scene_size = active = None
        if self.published_attention:
            num_scenes = int(batch.max()) + 1 if num_scenes is None and batch.numel() else (num_scenes or 0)
            scene_size = torch.bincount(batch, minlength=num_scenes)[batch].to(h.dtype)
            scene_edges = torch.bincount(batch[edge_index[1]], minlength=num_scenes)
            active = scene_edges[batch] > 0
        attention = []
        for layer in self.layers:
            h, c, alpha = layer(h, c, pos, edge_index, scene_size, active, return_attention=True)
            attention.append(alpha)
        if return_attention:
            return h, c, attention
        return h, c
