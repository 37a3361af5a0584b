"""A complete PnS adapter for a small GRU + Laplace-MDN predictor (docs/adapters.md's worked example, contract v2)."""

import torch
from torch import nn

import pns_plugin
from pns_plugin import AdapterInfo, CandidateEdges, PnSAdapter, PnSInputs, hookimpl


class MDNHead(nn.Module):
    """Laplace MDN decoder: encoding [B, D] -> loc, scale [B, M, T, 2] and mode logits [B, M]."""

    def __init__(self, dim: int = 32, modes: int = 6, steps: int = 12) -> None:
        super().__init__()
        self.modes, self.steps = modes, steps
        self.loc = nn.Linear(dim, modes * steps * 2)
        self.scale = nn.Linear(dim, modes * steps * 2)
        self.pi = nn.Linear(dim, modes)

    def forward(self, h):
        shape = (h.shape[0], self.modes, self.steps, 2)
        scale = nn.functional.elu(self.scale(h).view(shape)) + 1 + 1e-3
        return self.loc(h).view(shape), scale, self.pi(h)


class TinyPredictor(nn.Module):
    """obs [B, A, T_h, 2] (agent 0 is the target), agent_mask [B, A] -> a dict with the loss."""

    def __init__(self, dim: int = 32, steps: int = 12) -> None:
        super().__init__()
        self.encoder = nn.GRU(2, dim, batch_first=True)
        self.decoder = MDNHead(dim, steps=steps)

    def forward(self, obs, agent_mask, future=None):
        b, a, t, _ = obs.shape
        _, h = self.encoder(obs.reshape(b * a, t, 2))  # h: [1, B*A, D]
        loc, scale, pi = self.decoder(h[-1].view(b, a, -1)[:, 0])  # decode the target only
        out = {"loc": loc, "scale": scale, "pi": pi}
        if future is not None:  # winner-takes-all Laplace NLL + mode classification
            err = (loc - future[:, None]).norm(dim=-1).mean(-1)  # [B, M]
            best = err.argmin(1)
            rows = torch.arange(b)
            nll = (torch.log(2 * scale[rows, best]) + (future - loc[rows, best]).abs() / scale[rows, best])
            cls = nn.functional.cross_entropy(pi, best)
            out["loss"] = nll.sum(-1).mean() + cls
        return out


class TinyAdapter(PnSAdapter):
    """Where TinyPredictor keeps h_i, h_p and the decoder input (adapter contract v2)."""

    name = "tiny"
    successor_argument = "h"  # MDNHead.forward(h): the argument that carries the successor encodings
    captures = {"encoder": "encoder"}  # record model.encoder's output: the encodings of every agent

    def encoding_dim(self, model):
        return model.encoder.hidden_size

    def num_future_steps(self, model):
        return model.decoder.steps

    def fusion_site(self, model):
        return model.decoder

    def pns_inputs(self, model, ctx):
        obs, mask = ctx.inputs["obs"], ctx.inputs["agent_mask"]  # TinyPredictor.forward's arguments
        b, a, t, _ = obs.shape
        steps, h_all = ctx.last("encoder")  # nn.GRU: per-step outputs [B*A, T_h, D], last state [1, B*A, D]
        candidates = mask.clone()
        candidates[:, 0] = False  # the successor is never its own predecessor
        return PnSInputs(
            successor=ctx.successor,                            # [B, D]
            candidates=h_all[-1],                               # [B*A, D]
            edges=CandidateEdges.from_dense_mask(candidates),   # pool index b*A + a
            successor_trace=obs[:, 0],                          # [B, T_h, 2]
            candidate_trace=obs.reshape(b * a, t, 2),           # [B*A, T_h, 2], the same frame
            successor_tokens=steps.view(b, a, t, -1)[:, 0],     # [B, T_h, D] keys/values of Eq. 1
            successor_future=ctx.inputs["future"],              # [B, T_f, 2] in the traces' frame, or None
        )


class TinyPlugin:
    @hookimpl
    def pns_get_adapter(self, model):
        return TinyAdapter() if isinstance(model, TinyPredictor) else None

    @hookimpl
    def pns_adapter_info(self):
        return AdapterInfo("tiny", "GRU encoder + Laplace MDN (README example)", TinyAdapter)


if __name__ == "__main__":
    pns_plugin.register(TinyPlugin(), name="tiny")

    torch.manual_seed(0)
    obs, future = torch.randn(4, 5, 8, 2).cumsum(2), torch.randn(4, 12, 2).cumsum(1)
    agent_mask = torch.tensor([[True] * 5, [True] * 3 + [False] * 2, [True, False, False, False, False],
                               [True] * 4 + [False]])

    model = TinyPredictor()
    model.eval()
    before = model(obs, agent_mask)["loc"]

    model = pns_plugin.attach(model, top_k=2, loss_weight=0.5)   # same object, PnS inside
    model.train()
    out = model(obs, agent_mask, future)                           # loss already includes λ·L_PnS
    out["loss"].backward()
    trace = pns_plugin.pns_output(model)
    print(f"PnS loss {trace.loss.item():.3f}, predecessor probs {tuple(trace.probs.shape)}, "
          f"PnS parameters {sum(p.numel() for p in model.pns.parameters())}")

    pns_plugin.detach(model)                                       # back to the plain model
    model.eval()
    assert torch.equal(model(obs, agent_mask)["loc"], before)
    print("attach -> train step -> detach: original outputs restored")
