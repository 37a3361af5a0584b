"""LAformer (Liu et al., "LAformer: Trajectory Prediction for Autonomous Driving with Lane-Aware Scene
Constraints", 2023), map-free or with the HD-map lane-aware module, ready for PnS.

``LAformer(use_map=False)`` is the map-free baseline of the PnS paper's Table 2, ``use_map=True`` is
LAformer+HD; ``pns_plugin.attach(model)`` adds PnS through ``pns_adapters.laformer``.
"""

from pns_backbones.laformer.decoder import DecoderOutput, LaplaceGRUDecoder
from pns_backbones.laformer.encoder import (
    AGENT_FEATURES,
    AgentSubgraph,
    LAformerEncoder,
    LaneSubgraph,
    MapInteraction,
    agent_features,
)
from pns_backbones.laformer.global_graph import GlobalGraph, SingleHeadSelfAttention
from pns_backbones.laformer.lane_aware import DecoderResCat, LaneAwareModule, lane_labels, lane_nll
from pns_backbones.laformer.model import LAformer, count_parameters
from pns_backbones.laformer.refinement import TrajectoryRefinement, refinement_losses

__all__ = [
    "AGENT_FEATURES", "AgentSubgraph", "DecoderOutput", "DecoderResCat", "GlobalGraph", "LAformer",
    "LAformerEncoder", "LaneAwareModule", "LaneSubgraph", "LaplaceGRUDecoder", "MapInteraction",
    "SingleHeadSelfAttention", "TrajectoryRefinement", "agent_features", "count_parameters", "lane_labels",
    "lane_nll", "refinement_losses",
]
