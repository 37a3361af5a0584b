"""The README's worked example as it was for adapter contract v1 (read_batch / build_inputs / inject,
ctx.captures), kept verbatim below this docstring: a test proves that v1 adapters keep working, with a
DeprecationWarning."""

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
    """Where TinyPredictor keeps h_i, h_p and the decoder input."""

    name = "tiny"

    def encoding_dim(self, model):
        return model.encoder.hidden_size

    def num_future_steps(self, model):
        return model.decoder.steps

    def fusion_site(self, model):
        return model.decoder  # its first argument is the successor encoding

    def capture_sites(self, model):
        return {"encoder": model.encoder}  # the encodings of every agent (the candidates)

    def read_batch(self, model, args, kwargs):
        names = ("obs", "agent_mask", "future")
        return {**dict(zip(names, args)), **kwargs}

    def build_inputs(self, model, ctx, args, kwargs):
        obs, mask = ctx.batch["obs"], ctx.batch["agent_mask"]
        b, a, t, _ = obs.shape
        _, h_all = ctx.captures["encoder"][-1]
        candidates = mask.clone()
        candidates[:, 0] = False  # the successor is never its own predecessor
        return PnSInputs(
            successor=args[0],                                  # [B, D]
            candidates=h_all[-1],                               # [B*A, D]
            edges=CandidateEdges.from_dense_mask(candidates),   # pool index b*A + a
            successor_trace=obs[:, 0],                          # [B, T_h, 2]
            candidate_trace=obs.reshape(b * a, t, 2),           # [B*A, T_h, 2]
            successor_future=ctx.batch.get("future"),           # [B, T_f, 2] or None
        )

    def inject(self, model, fused, args, kwargs):
        return (fused, *args[1:]), kwargs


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
