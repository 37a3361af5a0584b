"""The pluggy hook specifications through which backbone adapters plug into PnS."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from pns_plugin.adapter import AdapterInfo, PnSAdapter

__all__ = ["hookspec", "hookimpl", "PROJECT_NAME", "ENTRY_POINT_GROUP"]

PROJECT_NAME = "pns_plugin"
ENTRY_POINT_GROUP = "pns_plugin"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)


@hookspec(firstresult=True)
def pns_get_adapter(model: Any) -> PnSAdapter | None:
    """Claim ``model``: return a :class:`~pns_plugin.PnSAdapter` for it, or ``None`` to pass.

    The first non-``None`` answer wins (plugins registered later are asked first, as in pytest).
    Keep this cheap and free of heavy imports: check the model's class, e.g. by name or
    ``isinstance`` against a class that is already imported.
    """


@hookspec
def pns_adapter_info() -> AdapterInfo | list[AdapterInfo]:
    """Describe the adapter(s) this plugin provides, for :func:`pns_plugin.list_adapters`."""
