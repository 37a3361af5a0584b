"""The pluggy hooks through which backbone adapters plug into PnS (project and entry-point group ``pns_plugin``).

A plugin is a module or an object with ``@hookimpl``-marked functions, found through an entry point
of group ``pns_plugin`` (``[project.entry-points.pns_plugin] my_backbone = "my_package.pns_adapter"``)
or registered at run time with :func:`pns_plugin.register`. It implements one or both hooks:

``pns_get_adapter(model) -> PnSAdapter | None``
    Claim ``model``: return an adapter for models you recognise, ``None`` for the others.
    ``firstresult``: the first non-``None`` answer wins (plugins registered later are asked first).

``pns_adapter_info() -> AdapterInfo | list[AdapterInfo]``
    Describe the adapter(s) this plugin provides: one :class:`~pns_plugin.AdapterInfo` **or a list of
    them** (a plugin may ship several adapters); :func:`pns_plugin.list_adapters` flattens the answers.
    An ``AdapterInfo`` with a ``factory`` makes ``attach(model, adapter=name)`` work.

Set ``PNS_PLUGIN_DISABLE_AUTOLOAD=1`` to skip loading entry points.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from pns_plugin.adapter import AdapterInfo, PnSAdapter

__all__ = ["pns_get_adapter", "pns_adapter_info", "hookspec", "hookimpl", "PROJECT_NAME", "ENTRY_POINT_GROUP"]

PROJECT_NAME = "pns_plugin"
ENTRY_POINT_GROUP = "pns_plugin"

#: Marks the hook specifications below (``pluggy.HookspecMarker("pns_plugin")``).
hookspec = pluggy.HookspecMarker(PROJECT_NAME)
#: Marks a plugin's hook implementations: ``@pns_plugin.hookimpl def pns_get_adapter(model): ...``.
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
    """Describe the adapter(s) this plugin provides, for :func:`pns_plugin.list_adapters`.

    Return one :class:`~pns_plugin.AdapterInfo`, or a list of them when the plugin provides several
    adapters; every answer of every plugin is flattened into one list sorted by name.
    """
