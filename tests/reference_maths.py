"""Plain reference implementations of the paper's equations, written from the paper and the docstrings only.

Nothing here calls the package's maths: every function re-does an equation with loops or dense
matrix products, reading at most a module's *parameters* (its weight tensors) so that the result can
be compared with the module's forward pass on the same weights. Activations, softmaxes, LayerNorms,
the GRU cell, multi-head attention, the Laplace NLL and the cross-entropies are written out by hand
(``exp``/``sum``, ``sigmoid``/``tanh`` of the gate equations, ...). The tests in
``tests/test_reference_equations.py`` compare them with the package in float64 at tight tolerances.

Shapes follow the package: ``S`` successors, ``C`` candidates, ``E`` pairs, ``T_h`` observed and ``T_f``
future steps, ``D`` the encoding width, ``N`` agents and ``M`` modes of an MDN.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

# ------------------------------------------------------------------------------------------ building blocks


def linear(x: Tensor, layer) -> Tensor:
    """``x W^T + b`` from an ``nn.Linear``'s tensors: ``[..., in]`` → ``[..., out]``."""
    y = x @ layer.weight.t()
    return y if layer.bias is None else y + layer.bias


def layer_norm(x: Tensor, norm) -> Tensor:
    """``(x − mean) / sqrt(var + eps) · γ + β`` over the last axis (biased variance), from an ``nn.LayerNorm``."""
    mean = x.sum(-1, keepdim=True) / x.shape[-1]
    var = ((x - mean) ** 2).sum(-1, keepdim=True) / x.shape[-1]
    return (x - mean) / torch.sqrt(var + norm.eps) * norm.weight + norm.bias


def relu(x: Tensor) -> Tensor:
    return torch.where(x > 0, x, torch.zeros_like(x))


def sigmoid(x: Tensor) -> Tensor:
    return 1.0 / (1.0 + torch.exp(-x))


def softmax(v: Tensor) -> Tensor:
    """Softmax of a 1-D tensor by ``exp`` / ``sum`` (max subtracted)."""
    e = torch.exp(v - v.max())
    return e / e.sum()


def log_softmax(v: Tensor) -> Tensor:
    m = v.max()
    return v - m - torch.log(torch.exp(v - m).sum())


def mlp(x: Tensor, seq) -> Tensor:
    """The package's PnS MLP ``Linear → LayerNorm → ReLU → (Dropout, off) → Linear`` from its five layers."""
    return linear(relu(layer_norm(linear(x, seq[0]), seq[1])), seq[4])


def gru(xs: Tensor, cell) -> Tensor:
    """A one-layer GRU over ``xs [T, in]`` from ``h_0 = 0``, the gate equations written out; → ``[T, H]``.

    ``r = σ(W_ir x + b_ir + W_hr h + b_hr)``, ``z = σ(W_iz x + b_iz + W_hz h + b_hz)``,
    ``n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))``, ``h' = (1 − z) ⊙ n + z ⊙ h`` (gates stacked r, z, n).
    """
    w_ih, w_hh, b_ih, b_hh = cell.weight_ih_l0, cell.weight_hh_l0, cell.bias_ih_l0, cell.bias_hh_l0
    hid = w_hh.shape[1]
    h = xs.new_zeros(hid)
    out = []
    for x in xs:
        gi = w_ih @ x + b_ih
        gh = w_hh @ h + b_hh
        r = sigmoid(gi[:hid] + gh[:hid])
        z = sigmoid(gi[hid : 2 * hid] + gh[hid : 2 * hid])
        n = torch.tanh(gi[2 * hid :] + r * gh[2 * hid :])
        h = (1 - z) * n + z * h
        out.append(h)
    return torch.stack(out)


def backbone_mlp(x: Tensor, module) -> Tensor:
    """``pns_backbones.common.MLP``: ``Linear → LayerNorm → ReLU`` (``→ Linear`` when it has four layers)."""
    net = module.net
    y = relu(layer_norm(linear(x, net[0]), net[1]))
    return linear(y, net[3]) if len(net) > 3 else y


def elu(x: Tensor) -> Tensor:
    return torch.where(x > 0, x, torch.exp(x) - 1)


def lstm(xs: Tensor, h: Tensor, c: Tensor, cell) -> Tensor:
    """A one-layer LSTM over ``xs [T, in]`` from ``(h, c)``, gates stacked ``i, f, g, o``; → ``[T, H]``.

    ``i, f, o = σ(·)``, ``g = tanh(·)`` of ``W_i x + b_i + W_h h + b_h``; ``c' = f ⊙ c + i ⊙ g``, ``h' = o ⊙ tanh(c')``.
    """
    hid = h.shape[0]
    out = []
    for x in xs:
        gates = cell.weight_ih_l0 @ x + cell.bias_ih_l0 + cell.weight_hh_l0 @ h + cell.bias_hh_l0
        i, f = sigmoid(gates[:hid]), sigmoid(gates[hid : 2 * hid])
        g, o = torch.tanh(gates[2 * hid : 3 * hid]), sigmoid(gates[3 * hid :])
        c = f * c + i * g
        h = o * torch.tanh(c)
        out.append(h)
    return torch.stack(out)


def gatraj_decoder(dec, h: Tensor, c: Tensor, x_encoded: Tensor, step_input: Tensor | None = None):
    """GATraj's Laplace MDN decoder as its docstring states it, agent by agent and mode by mode.

    ``mode = MLP(x)`` → ``M`` embeddings; ``π_m = MLP(MLP([h ; mode_m]))``; an LSTM from ``(h, c)`` fed
    ``mode_m (+ step_input_t)`` for ``T_f`` steps; ``loc = MLP(out)``, ``scale = ELU(MLP(out)) + 1 + min_scale``.

    Returns ``loc, scale [N, M, T_f, 2]`` and ``pi [N, M]``.
    """
    n, m, d, t = h.shape[0], dec.num_modes, dec.hidden_dim, dec.pred_len
    loc, scale, pi = h.new_zeros(n, m, t, 2), h.new_zeros(n, m, t, 2), h.new_zeros(n, m)
    for a in range(n):
        modes = backbone_mlp(x_encoded[a], dec.mode_proj).view(m, d)
        for k in range(m):
            pi[a, k] = backbone_mlp(backbone_mlp(torch.cat([h[a], modes[k]]), dec.pi[0]), dec.pi[1])[0]
            xs = modes[k].expand(t, d) + (step_input[a] if step_input is not None else 0)
            out = lstm(xs, h[a], c[a], dec.lstm)
            loc[a, k] = backbone_mlp(out, dec.loc)
            scale[a, k] = elu(backbone_mlp(out, dec.scale)) + 1.0 + dec.min_scale
    return loc, scale, pi


def multi_head_attention(query: Tensor, keys: Tensor, valid: Tensor, mha) -> Tensor:
    """``nn.MultiheadAttention`` (packed projections) for one query ``[D]`` over ``keys [L, D]``
    (``valid [L]`` bool), head by head: ``softmax(q_h k_h^T / sqrt(d_h)) v_h``, then the output projection."""
    dim = query.shape[0]
    heads = mha.num_heads
    d_h = dim // heads
    w_q, w_k, w_v = mha.in_proj_weight[:dim], mha.in_proj_weight[dim : 2 * dim], mha.in_proj_weight[2 * dim :]
    b_q, b_k, b_v = mha.in_proj_bias[:dim], mha.in_proj_bias[dim : 2 * dim], mha.in_proj_bias[2 * dim :]
    q = w_q @ query + b_q
    rows = [l for l in range(keys.shape[0]) if bool(valid[l])]
    out = []
    for h in range(heads):
        sl = slice(h * d_h, (h + 1) * d_h)
        scores = torch.stack([(q[sl] * (w_k[sl] @ keys[l] + b_k[sl])).sum() / math.sqrt(d_h) for l in rows])
        a = softmax(scores)
        out.append(sum(a[j] * (w_v[sl] @ keys[l] + b_v[sl]) for j, l in enumerate(rows)))
    return mha.out_proj.weight @ torch.cat(out) + mha.out_proj.bias


# ------------------------------------------------------------------------------------------ Eq. 1–3


def tracer_attention(tracer, tokens: Tensor, token_mask: Tensor | None, h_p: Tensor, successor_of_edge) -> Tensor:
    r"""Eq. 1 for every pair: ``s^{i,p} = W_O [softmax(Q_h K_h^T / sqrt(d_h)) V_h]_h + b_O`` with
    ``Q = W_Q h^p + b_Q`` and ``K, V = W_{K,V} h^i_l + b`` over the successor's tokens ``l``.

    Args:
        tracer: a ``PredecessorTracer`` (its ``query``, ``key``, ``value``, ``out`` layers are read).
        tokens: ``[S, L, D]``; token_mask: ``[S, L]`` bool or ``None``. A successor without any valid
            token attends uniformly over all ``L`` (the documented fallback, instead of NaN).
        h_p: ``[E, D]`` the query input of each pair; successor_of_edge: ``E`` ints.

    Returns:
        ``[E, D]``.
    """
    dim, heads = tracer.dim, tracer.num_heads
    d_h = dim // heads
    wq, bq = tracer.query.weight, tracer.query.bias
    wk, bk = tracer.key.weight, tracer.key.bias
    wv, bv = tracer.value.weight, tracer.value.bias
    rows = []
    for e, i in enumerate(successor_of_edge):
        q = wq @ h_p[e] + bq
        num_tokens = tokens.shape[1]
        valid = [True] * num_tokens if token_mask is None else [bool(m) for m in token_mask[i]]
        ctx = []
        for h in range(heads):
            sl = slice(h * d_h, (h + 1) * d_h)
            keys = [wk[sl] @ tokens[i, l] + bk[sl] for l in range(num_tokens)]
            values = [wv[sl] @ tokens[i, l] + bv[sl] for l in range(num_tokens)]
            if any(valid):
                used = [l for l in range(num_tokens) if valid[l]]
                a = softmax(torch.stack([(q[sl] * keys[l]).sum() / math.sqrt(d_h) for l in used]))
            else:
                used = list(range(num_tokens))
                a = torch.full((num_tokens,), 1.0 / num_tokens, dtype=tokens.dtype)
            ctx.append(sum(a[j] * values[l] for j, l in enumerate(used)))
        rows.append(tracer.out.weight @ torch.cat(ctx) + tracer.out.bias)
    return torch.stack(rows) if rows else h_p.new_zeros(0, dim)


def tracer_logits(tracer, successor: Tensor, candidates: Tensor, successor_index, candidate_index, tokens: Tensor,
                  token_mask: Tensor | None = None) -> Tensor:
    r"""Eq. 2: ``π_t(h^i, h^p) = MLP([h^i ; h^p ; s^{i,p}])_t`` for every pair, ``[E, T_f]``."""
    succ, cand = [int(i) for i in successor_index], [int(j) for j in candidate_index]
    h_p = candidates[cand] if cand else candidates.new_zeros(0, tracer.dim)
    s = tracer_attention(tracer, tokens, token_mask, h_p, succ)
    return torch.stack([mlp(torch.cat([successor[i], h_p[e], s[e]]), tracer.score) for e, i in enumerate(succ)])


def per_successor_log_softmax(logits: Tensor, successor_index, num_successors: int) -> Tensor:
    """Eq. 3: the log-softmax of ``logits [E, T_f]`` over the pairs of each successor, step by step."""
    out = torch.zeros_like(logits)
    succ = [int(i) for i in successor_index]
    for i in range(num_successors):
        ids = [e for e, s in enumerate(succ) if s == i]
        for t in range(logits.shape[1]):
            if ids:
                out[ids, t] = log_softmax(logits[ids, t])
    return out


# ------------------------------------------------------------------------------------------ Eq. 4–5


def _last_true(mask_row) -> int:
    """Index of the last ``True`` of a 1-D bool row, ``-1`` when none."""
    last = -1
    for t, m in enumerate(mask_row):
        if bool(m):
            last = t
    return last


def successor_frame(points: Tensor, origin: Tensor, heading: float) -> Tensor:
    """``[T, 2]`` points in the frame at ``origin`` with ``+x`` along ``heading``: ``Rot(−heading)(p − origin)``."""
    c, s = math.cos(heading), math.sin(heading)
    rel = points - origin
    return torch.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], dim=-1)


def frame_of(trace: Tensor, mask) -> tuple[Tensor, float]:
    """The successor's frame: origin = last observed position (0 when never observed), heading = the
    direction of the last displacement between two observed consecutive steps, 0 when that displacement
    is at most 1 mm (static) or there is none."""
    t_h = trace.shape[0]
    last = _last_true(mask)
    origin = trace[last] if last >= 0 else trace.new_zeros(2)
    heading = 0.0
    for t in range(t_h - 1, 0, -1):
        if bool(mask[t]) and bool(mask[t - 1]):
            dx, dy = float(trace[t, 0] - trace[t - 1, 0]), float(trace[t, 1] - trace[t - 1, 1])
            if math.hypot(dx, dy) > 1e-3:
                heading = math.atan2(dy, dx)
            break
    return origin, heading


def successor_frame_encoder(enc, successor_index, candidate_index, num_successors: int, successor_trace: Tensor,
                            candidate_trace: Tensor, successor_mask: Tensor | None = None,
                            candidate_mask: Tensor | None = None) -> dict[str, Tensor]:
    r"""Eq. 4–5 as the ``SuccessorFrameEncoder`` docstring states them, successor by successor.

    Every trace of successor ``i``'s scene is put in ``i``'s frame (:func:`frame_of`) and divided by
    ``enc.scale``; per step ``x_t = [x̃_t, m_t]`` (``x̃ = 0`` where not observed); ``h^o = GRU(MLP(x))``
    over all steps (Eq. 4); then per step ``t`` every member ``o`` of ``{i} ∪ N(i)`` gets
    ``LayerNorm(h^o_t + SelfAtt(h^o_t))`` with the successor and the candidates observed at ``t`` as keys
    (Eq. 5 with the documented LayerNorm). ``h^i``, ``h^p`` are the states at the last observed step.
    Horizons of different lengths are aligned at their end (the shorter padded at its start as unobserved).

    Returns:
        ``{"successor": [S, D], "candidates": [E, D], "tokens": [S, T, D]}``.
    """
    s_mask = successor_mask if successor_mask is not None else torch.ones(successor_trace.shape[:2], dtype=torch.bool)
    c_mask = candidate_mask if candidate_mask is not None else torch.ones(candidate_trace.shape[:2], dtype=torch.bool)
    t_h = max(successor_trace.shape[1], candidate_trace.shape[1])

    def pad(trace, mask):
        missing = t_h - trace.shape[1]
        return (torch.cat([trace.new_zeros(trace.shape[0], missing, 2), trace], 1),
                torch.cat([mask.new_zeros(mask.shape[0], missing), mask], 1))

    successor_trace, s_mask = pad(successor_trace, s_mask.bool())
    candidate_trace, c_mask = pad(candidate_trace, c_mask.bool())
    succ, cand = [int(i) for i in successor_index], [int(j) for j in candidate_index]

    def encode(points, mask):  # Eq. 4 for one sequence in the successor's frame
        x = torch.where(mask[:, None], points / enc.scale, torch.zeros_like(points))
        feats = torch.cat([x, mask[:, None].to(points.dtype)], dim=-1)
        return gru(mlp(feats, enc.embed), enc.gru)  # [T, D]

    dim = enc.dim
    out_succ = successor_trace.new_zeros(num_successors, dim)
    out_tokens = successor_trace.new_zeros(num_successors, t_h, dim)
    out_cand = successor_trace.new_zeros(len(succ), dim)
    for i in range(num_successors):
        origin, heading = frame_of(successor_trace[i], s_mask[i])
        mine = [e for e, s in enumerate(succ) if s == i]
        states = [encode(successor_frame(successor_trace[i], origin, heading), s_mask[i])]
        masks = [torch.ones(t_h, dtype=torch.bool)]  # the successor is a key at every step
        for e in mine:
            states.append(encode(successor_frame(candidate_trace[cand[e]], origin, heading), c_mask[cand[e]]))
            masks.append(c_mask[cand[e]])
        valid = torch.stack(masks)  # [1 + W, T]
        after = [[None] * t_h for _ in states]
        for t in range(t_h):
            keys = torch.stack([h[t] for h in states])
            for m, h in enumerate(states):
                att = multi_head_attention(h[t], keys, valid[:, t], enc.attend)
                after[m][t] = layer_norm(h[t] + att, enc.norm)
        tokens = torch.stack(after[0])
        out_tokens[i] = tokens
        last = _last_true(s_mask[i])
        out_succ[i] = tokens[last if last >= 0 else t_h - 1]
        for m, e in enumerate(mine, start=1):
            last = _last_true(c_mask[cand[e]])
            out_cand[e] = after[m][last if last >= 0 else t_h - 1]
    return {"successor": out_succ, "candidates": out_cand, "tokens": out_tokens}


# ------------------------------------------------------------------------------------------ labels (Eq. 8 docs)


def predecessor_labels(successor_index, candidate_index, future: Tensor, trace: Tensor, trace_mask=None,
                       future_mask=None, distance: str = "l2", max_distance: float | None = None) -> Tensor:
    """``label[i, t] = argmin_e min_τ φ(Y_t^i − X_τ^{cand(e)})`` in plain Python floats (strict ``<``: ties go to
    the earliest edge; no valid vertex or no candidate: ``-1``; beyond ``max_distance``: ``-1``)."""
    succ, cand = [int(i) for i in successor_index], [int(j) for j in candidate_index]
    fut, tr = future.tolist(), trace.tolist()
    tm = trace_mask.tolist() if trace_mask is not None else None
    fm = future_mask.tolist() if future_mask is not None else None
    num_succ, num_steps = future.shape[0], future.shape[1]
    mine: list[list[int]] = [[] for _ in range(num_succ)]
    for e, i in enumerate(succ):
        mine[i].append(e)
    labels = [[-1] * num_steps for _ in range(num_succ)]
    for i in range(num_succ):
        for t in range(num_steps):
            if fm is not None and not fm[i][t]:
                continue
            yx, yy = fut[i][t]
            best, best_e = math.inf, -1
            for e in mine[i]:
                for tau, (px, py) in enumerate(tr[cand[e]]):
                    if tm is not None and not tm[cand[e]][tau]:
                        continue
                    dx, dy = yx - px, yy - py
                    d = math.sqrt(dx * dx + dy * dy) if distance == "l2" else abs(dx) + abs(dy)
                    if d < best:
                        best, best_e = d, e
            if best_e >= 0 and (max_distance is None or best <= max_distance):
                labels[i][t] = best_e
    return torch.tensor(labels, dtype=torch.long).reshape(num_succ, num_steps)


# ------------------------------------------------------------------------------------------ losses (Eq. 7–10)


def pns_loss(logits: Tensor, successor_index, num_successors: int, labels: Tensor) -> Tensor:
    """Eq. 7: ``L_PnS = mean_i Σ_{t labelled} −log softmax_{e ∈ i}(logits[:, t])[label_t]`` over the successors
    with at least one labelled step (0 when none)."""
    log_p = per_successor_log_softmax(logits, successor_index, num_successors)
    total, count = logits.new_zeros(()), 0
    for i in range(num_successors):
        steps = [t for t in range(labels.shape[1]) if int(labels[i, t]) >= 0]
        if steps:
            total = total - sum(log_p[int(labels[i, t]), t] for t in steps)
            count += 1
    return total / count if count else total


def mdn_terms(loc: Tensor, scale: Tensor, pi: Tensor, target: Tensor, mask: Tensor | None = None,
              step_reduction: str = "mean", coord_reduction: str = "sum") -> dict[str, Tensor]:
    r"""Eq. 8–9, agent by agent.

    ``m* = argmin_m ADE_m`` (mean L2 over the valid steps); ``L_NLL = Σ_t [log 2b + |y − μ| / b]`` of mode
    ``m*``, summed over ``x, y`` (``coord_reduction="sum"``) or averaged over them (``"mean"``), then averaged
    (``step_reduction="mean"``, the paper's ``1/t_f Σ_t``) or summed (``"sum"``) over the valid steps;
    ``L_cls = −Σ_m q_m log softmax(π)_m`` with ``q = softmax(−ADE)`` (HiVT's soft target). Both averaged
    over agents.

    Shapes: ``loc, scale [N, M, T, 2]``, ``pi [N, M]``, ``target [N, T, 2]``, ``mask [N, T]``.
    """
    n, m, t = loc.shape[:3]
    regs, clss = [], []
    for a in range(n):
        steps = [s for s in range(t) if mask is None or bool(mask[a, s])]
        ade = torch.stack([
            sum(torch.sqrt(((loc[a, k, s] - target[a, s]) ** 2).sum()) for s in steps) / max(len(steps), 1)
            if steps else loc.new_zeros(()) for k in range(m)])
        best = min(range(m), key=lambda k: float(ade[k].detach()))  # first minimum
        per_step = []
        for s in steps:
            b, mu, y = scale[a, best, s], loc[a, best, s], target[a, s]
            coords = torch.log(2 * b) + torch.abs(y - mu) / b
            per_step.append(coords.sum() if coord_reduction == "sum" else coords.sum() / 2)
        total = sum(per_step) if per_step else loc.new_zeros(())
        regs.append(total / max(len(steps), 1) if step_reduction == "mean" else total)
        q = softmax(-ade)
        clss.append(-(q * log_softmax(pi[a])).sum())
    reg, cls = torch.stack(regs).mean(), torch.stack(clss).mean()
    return {"reg": reg, "cls": cls, "loss": reg + cls}
