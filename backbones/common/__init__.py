"""Parts shared by the backbones: MLP blocks, HiVT-style initialisation, the Laplace MDN loss."""

from pns_backbones.common.laplace import best_mode, laplace_nll, mdn_loss, soft_target_cross_entropy
from pns_backbones.common.layers import MLP, init_weights

__all__ = ["MLP", "best_mode", "init_weights", "laplace_nll", "mdn_loss", "soft_target_cross_entropy"]
