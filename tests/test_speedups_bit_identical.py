"""Issue 38's speed-ups of the default path compute the same numbers bit for bit (``torch.equal``, not allclose).

Each speed-up keeps its old implementation here, as a reference only (not in the library): a training forward,
loss and backward on real batches (GATraj on ETH/UCY zara2, LAformer on Argoverse 1, batch 16, both PnS
forms), once with the library's code and once with the reference patched in, from the same seed and the same
batch; the outputs, the losses and every parameter's gradient must be equal element for element. The 160
committed run records are reused only if the default code computes the same numbers (``pns reproduce
fingerprint`` checks the same thing on whole tiny runs).
"""

from __future__ import annotations

import pytest
import torch

from pns_plugin.core import encoder as encoder_module
from pns_plugin.core.encoder import SuccessorFrameEncoder, SuccessorFrameEncoding, _last_index, _left_pad
from pns_plugin.core.geometry import to_successor_frame
from pns_plugin.core.labels import heading_from_trace, last_valid
from pns_plugin.core.segment import SegmentLayout

pytestmark = pytest.mark.usefixtures("data_root")


def reference_encoder_forward(self, edges, successor_trace, candidate_trace, successor_trace_mask=None,
                              candidate_trace_mask=None, layout=None):
    """``SuccessorFrameEncoder.forward`` before issue 38: the dense view built pair-major ``[S, 1 + W, T_h, D]``
    and permuted (copied) into the attention's groups; every pair's ``[T_h, D]`` states gathered, then the
    last observed step picked."""
    device = successor_trace.device
    s_mask = successor_trace_mask if successor_trace_mask is not None else torch.ones(
        successor_trace.shape[:2], dtype=torch.bool, device=device)
    c_mask = candidate_trace_mask if candidate_trace_mask is not None else torch.ones(
        candidate_trace.shape[:2], dtype=torch.bool, device=device)
    t_h = max(successor_trace.shape[1], candidate_trace.shape[1])
    successor_trace, s_mask = _left_pad(successor_trace, s_mask.bool(), t_h)
    candidate_trace, c_mask = _left_pad(candidate_trace, c_mask.bool(), t_h)
    s = successor_trace.shape[0]
    origin = torch.nan_to_num(last_valid(successor_trace, s_mask), nan=0.0)
    heading = torch.nan_to_num(heading_from_trace(successor_trace, s_mask), nan=0.0)
    succ, cand = edges.successor_index, edges.candidate_index
    own = to_successor_frame(successor_trace, origin, heading)
    seen = to_successor_frame(candidate_trace[cand], origin[succ], heading[succ])
    e_mask = c_mask[cand]
    states = self._sequences(torch.cat([own, seen]), torch.cat([s_mask, e_mask]))
    h_succ, h_edge = states[:s], states[s:]
    layout = layout if layout is not None else SegmentLayout(succ, s)
    width = int(layout.width)
    rows = torch.arange(s, device=device)
    cells = h_succ.new_zeros(s, 1 + width, t_h, self.dim)
    valid = torch.zeros(s, 1 + width, t_h, dtype=torch.bool, device=device)
    cells[rows, 0] = h_succ
    valid[rows, 0] = True
    slot = None
    if edges.num_edges:
        slot = layout.slot
        cells[succ, 1 + slot] = h_edge
        valid[succ, 1 + slot] = e_mask
    group = cells.permute(0, 2, 1, 3).reshape(s * t_h, 1 + width, self.dim)
    keep = valid.permute(0, 2, 1).reshape(s * t_h, 1 + width)
    att, _ = self.attend(group, group, group, key_padding_mask=~keep, need_weights=False)
    group = self.norm(group + att)
    group = group.view(s, t_h, 1 + width, self.dim)
    tokens = group[:, :, 0]
    per_edge = group[succ, :, 1 + slot] if slot is not None else h_edge.new_zeros(0, t_h, self.dim)
    last_s = _last_index(s_mask)
    last_e = _last_index(e_mask)
    successor = tokens[rows, last_s]
    candidates = per_edge[torch.arange(edges.num_edges, device=device), last_e] if edges.num_edges else \
        h_edge.new_zeros(0, self.dim)
    return SuccessorFrameEncoding(successor, candidates, tokens, s_mask)


#: (backbone, constructor arguments of the run records, data spec fields)
MODELS = {
    "gatraj_zara2": ("gatraj", {"hidden_dim": 64, "loss_reduction": "official", "num_modes": 20, "obs_len": 8,
                                "pred_len": 12, "published_attention": True},
                     {"dataset": "eth_ucy", "subset": "zara2", "protocol": "gatraj", "min_agents": 1,
                      "val_fraction": 0.1}),
    "laformer_av1": ("laformer", {"hidden_dim": 64, "num_modes": 10, "obs_len": 5, "pred_len": 6,
                                  "refinement": False, "use_map": False},
                     {"dataset": "argoverse1", "rate_hz": 2, "map": None, "targets": "focal"}),
}
_BATCHES: dict[str, list] = {}


def _batches(name: str, root) -> list:
    """The first training batch of 16 (shuffled by seed 0, as ``pns train`` builds it)."""
    if name not in _BATCHES:
        from pns_plugin.data.registry import build_loader
        from pns_plugin.data.spec import DataSpec

        spec = DataSpec(**MODELS[name][2], data_root=str(root), batch_size=16, num_workers=0, seed=0)
        _BATCHES[name] = [next(iter(build_loader(spec, "train", train=True, progress=False)))]
    return _BATCHES[name]


def _train_steps(name: str, form: str, root) -> tuple[list[dict], list[dict]]:
    """Training forwards + backwards + Adam steps from seed 0 (one per batch): per step, the outputs and losses, and the
    gradients by parameter name (read before the optimiser step)."""
    from pns_plugin import PnSConfig
    from pns_plugin.engine.models import ModelSpec, build_model
    from pns_plugin.engine.runtime import seed_everything

    backbone, kwargs, _ = MODELS[name]
    seed_everything(0)
    model = build_model(ModelSpec(backbone, dict(kwargs), PnSConfig.from_form(form).to_dict()))
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, foreach=True)
    outs, grads = [], []
    for i, batch in enumerate(_batches(name, root)):
        torch.manual_seed(100 + i)
        out = model(batch)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        outs.append({k: v.detach().clone() for k, v in out.items() if isinstance(v, torch.Tensor)})
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
        opt.step()
    return outs, grads


@pytest.mark.parametrize("form", ["paper", "extended"])
@pytest.mark.parametrize("name", list(MODELS))
def test_successor_frame_encoder_layout_is_bit_identical(name, form, data_root, monkeypatch):
    torch.set_num_threads(1)
    new_out, new_grad = _train_steps(name, form, data_root)
    monkeypatch.setattr(SuccessorFrameEncoder, "forward", reference_encoder_forward)
    assert encoder_module.SuccessorFrameEncoder.forward is reference_encoder_forward
    old_out, old_grad = _train_steps(name, form, data_root)
    for step, (a, b) in enumerate(zip(new_out, old_out)):
        assert set(a) == set(b) and {"loss", "loc"} <= set(a)
        for key in a:
            assert torch.equal(a[key], b[key]), f"step {step}: output {key} differs"
    for step, (a, b) in enumerate(zip(new_grad, old_grad)):
        assert set(a) == set(b)
        if form == "paper":
            assert any(n.startswith("pns.encoder.") for n in a)  # the encoder is in the graph
        for key in a:
            assert torch.equal(a[key], b[key]), f"step {step}: gradient of {key} differs"
