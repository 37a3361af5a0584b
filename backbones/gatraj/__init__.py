"""GATraj (graph- and attention-based multi-agent trajectory prediction) re-implemented on PyTorch Geometric."""

from .decoder import LaplaceMDNDecoder
from .encoder import TemporalEncoder
from .interaction import GATrajInteraction, SceneGraph, StateRefinementLayer, published_softmax
from .model import PUBLISHED_NUM_PARAMETERS, GATraj, count_parameters

__all__ = [
    "GATraj", "GATrajInteraction", "LaplaceMDNDecoder", "PUBLISHED_NUM_PARAMETERS", "SceneGraph",
    "StateRefinementLayer", "TemporalEncoder", "count_parameters", "published_softmax",
]
