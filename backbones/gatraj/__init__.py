"""GATraj (graph- and attention-based multi-agent trajectory prediction) re-implemented on PyTorch Geometric."""

from pns_backbones.gatraj.decoder import LaplaceMDNDecoder, MDNPrediction
from pns_backbones.gatraj.encoder import TemporalEncoder
from pns_backbones.gatraj.interaction import GATrajInteraction, SceneGraph, StateRefinementLayer, published_softmax
from pns_backbones.gatraj.model import PUBLISHED_NUM_PARAMETERS, GATraj, count_parameters

__all__ = [
    "GATraj", "GATrajInteraction", "LaplaceMDNDecoder", "MDNPrediction", "PUBLISHED_NUM_PARAMETERS", "SceneGraph",
    "StateRefinementLayer", "TemporalEncoder", "count_parameters", "published_softmax",
]
