"""Small building blocks shared by the backbones (MLP with LayerNorm, HiVT-style weight init)."""

from __future__ import annotations

from pns_backbones.common.recurrent import LSTM
from torch import Tensor, nn

__all__ = ["MLP", "init_weights"]


class MLP(nn.Module):
    """``Linear → LayerNorm → ReLU`` (optionally ``→ Linear``).

    Args:
        in_dim: input width.
        out_dim: output width.
        hidden_dim: if given, a second ``Linear(hidden_dim → out_dim)`` follows the activation and the
            first layer maps to ``hidden_dim``.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden_dim: int | None = None) -> None:
        super().__init__()
        width = hidden_dim or out_dim
        layers: list[nn.Module] = [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU(inplace=True)]
        if hidden_dim is not None:
            layers.append(nn.Linear(hidden_dim, out_dim))
        self.net = nn.Sequential(*layers)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.net.apply(init_weights)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def init_weights(module: nn.Module) -> None:
    """HiVT-style init: xavier Linear/zero bias, unit LayerNorm, xavier/orthogonal recurrent weights.

    For LSTMs the forget-gate chunk of ``bias_hh`` starts at 1 (as in the official GATraj/HiVT code).
    """
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, (nn.LSTM, nn.GRU, LSTM)):
        lstm = isinstance(module, (nn.LSTM, LSTM))
        gates = 4 if lstm else 3
        for name, param in module.named_parameters():
            if "weight_ih" in name:
                for chunk in param.chunk(gates, 0):
                    nn.init.xavier_uniform_(chunk)
            elif "weight_hh" in name:
                for chunk in param.chunk(gates, 0):
                    nn.init.orthogonal_(chunk)
            elif "bias_ih" in name:
                nn.init.zeros_(param)
            elif "bias_hh" in name:
                nn.init.zeros_(param)
                if lstm:
                    nn.init.ones_(param.chunk(4, 0)[1])
