"""pns_plugin: Predecessor-and-Successor (PnS) predecessor tracing for any MDN trajectory predictor.

``model = pns_plugin.attach(model)`` adds the predecessor-tracing module of Liu, Cheng & Yang,
"Tracing the Influence of Predecessors on Trajectory Prediction" (ICCV 2023 workshops) to a
backbone that a registered adapter claims; ``pns_plugin.detach(model)`` removes it again.
"""

from pns_plugin.adapter import (
    AdapterError,
    AdapterInfo,
    Capture,
    ForwardContext,
    PnSAdapter,
    UnreadableOutputError,
)
from pns_plugin.attach import AttachError, attach, detach, is_attached, pns_loss_of, pns_output, pns_state_dict
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import PnSError
from pns_plugin.core.labels import filter_candidates, predecessor_labels
from pns_plugin.core.loss import pns_loss, tracing_accuracy
from pns_plugin.core.module import PnSInputs, PnSModule, PnSOutput
from pns_plugin.hookspecs import hookimpl, hookspec
from pns_plugin.registry import (
    RegistrationError,
    UnknownModelError,
    find_adapter,
    get_plugin_manager,
    list_adapters,
    register,
    reload_plugins,
    unregister,
)

__version__ = "0.1.0"

__all__ = [
    "AdapterError", "AdapterInfo", "AttachError", "CandidateEdges", "Capture", "ForwardContext", "PnSAdapter",
    "PnSConfig", "PnSError", "PnSInputs", "PnSModule", "PnSOutput", "RegistrationError", "UnknownModelError",
    "UnreadableOutputError", "attach", "detach", "filter_candidates", "find_adapter",
    "get_plugin_manager", "hookimpl", "hookspec", "is_attached", "list_adapters", "pns_loss", "pns_loss_of",
    "pns_output", "pns_state_dict", "predecessor_labels", "register", "reload_plugins", "tracing_accuracy",
    "unregister",
]
