"""GATraj's temporal encoder: per-agent Conv1d → Transformer over the observed steps → LSTM."""

from __future__ import annotations

from pns_backbones.common import MLP
from pns_backbones.common.recurrent import LSTM
from torch import Tensor, nn

from pns_plugin.core.errors import InputError

__all__ = ["TemporalEncoder"]


class TemporalEncoder(nn.Module):
    """Encodes each agent's observed motion on its own (no cross-agent mixing).

    ``x = Conv1d(v)``; ``x = x + MLP(x)``; ``y = Transformer(x) + x`` (3 post-norm layers over the
    ``T_in`` steps, no positional encoding, no padding mask); ``(h, c) = LSTM(y)``;
    ``x_encoded = MLP(h) + h``.

    Initialisation follows the official code: Kaiming-normal (``fan_out``, zero bias) for the
    convolution, PyTorch's default initialisation for everything else.

    Args:
        hidden_dim: width ``D`` (64).
        num_heads: attention heads of the transformer layers (8).
        num_layers: number of transformer layers (3).
        dropout: dropout of the transformer layers (0.1, PyTorch's default).
        in_dim: input channels (2: the velocity ``Δx, Δy`` per step).

    Shapes:
        input ``velocity [N, T_in, in_dim]`` (GATraj: ``T_in = 7`` offsets of the 8 observed
        positions); outputs ``tokens [N, T_in, D]`` (the sequence fed to the LSTM: the transformer
        output plus its outer residual), ``h, c, x_encoded [N, D]``.
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        num_heads: int = 8,
        num_layers: int = 3,
        dropout: float = 0.1,
        in_dim: int = 2,
    ) -> None:
        super().__init__()
        if hidden_dim % num_heads:
            raise InputError(f"TemporalEncoder: hidden_dim {hidden_dim} must be divisible by num_heads {num_heads}")
        self.hidden_dim = hidden_dim
        self.conv = nn.Conv1d(in_dim, hidden_dim, kernel_size=3, padding=1)
        self.input_mlp = MLP(hidden_dim, hidden_dim)
        layer = nn.TransformerEncoderLayer(
            hidden_dim, num_heads, dim_feedforward=hidden_dim, dropout=dropout, batch_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        self.lstm = LSTM(hidden_dim, hidden_dim)  # nn.LSTM that torch.compile can trace
        self.output_mlp = MLP(hidden_dim, hidden_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PyTorch default init everywhere (as the official ``basemodel``), Kaiming for the conv."""
        for module in self.modules():
            if module is not self and isinstance(module, (nn.Linear, nn.LayerNorm, LSTM)):
                module.reset_parameters()
        for module in self.modules():
            if isinstance(module, nn.MultiheadAttention):
                module._reset_parameters()
        nn.init.kaiming_normal_(self.conv.weight, mode="fan_out", nonlinearity="relu")
        nn.init.zeros_(self.conv.bias)

    def forward(self, velocity: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Encode ``velocity [N, T_in, in_dim]``; returns ``(tokens, h, c, x_encoded)`` (see class doc)."""
        x = self.conv(velocity.transpose(1, 2)).transpose(1, 2)  # [N, T_in, D]
        x = x + self.input_mlp(x)
        tokens = self.transformer(x) + x
        _, (h, c) = self.lstm(tokens)
        h, c = h[0], c[0]
        x_encoded = self.output_mlp(h) + h
        return tokens, h, c, x_encoded
