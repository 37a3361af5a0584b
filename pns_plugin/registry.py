"""The plugin manager: entry points of group ``pns_plugin`` plus run-time registration."""

from __future__ import annotations

import importlib.metadata
import os
import threading
import warnings
from typing import Any

import pluggy

from pns_plugin import hookspecs
from pns_plugin.adapter import AdapterError, AdapterInfo, PnSAdapter
from pns_plugin.core.errors import PnSError

__all__ = [
    "get_plugin_manager", "register", "unregister", "list_adapters", "find_adapter", "reload_plugins",
    "UnknownModelError", "RegistrationError",
]

_lock = threading.Lock()
_manager: pluggy.PluginManager | None = None

#: Set to ``1`` to skip loading entry points (only run-time ``register`` calls count).
DISABLE_AUTOLOAD_ENV = "PNS_PLUGIN_DISABLE_AUTOLOAD"


class RegistrationError(PnSError, ValueError):
    """A plugin cannot be registered (its name is taken or blocked)."""


class UnknownModelError(PnSError, TypeError):
    """No registered adapter claims the model given to :func:`pns_plugin.attach`."""


def _load_entry_points(pm: pluggy.PluginManager) -> None:
    """Register every entry point of group ``pns_plugin``; a broken plugin warns, never blocks the rest."""
    for ep in importlib.metadata.entry_points(group=hookspecs.ENTRY_POINT_GROUP):
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        try:
            plugin = ep.load()
        except Exception as exc:  # noqa: BLE001 - report and carry on, like pytest's -p errors
            warnings.warn(
                f"pns_plugin: could not load plugin {ep.name!r} ({ep.value}) from entry-point group "
                f"{hookspecs.ENTRY_POINT_GROUP!r}: {type(exc).__name__}: {exc}",
                RuntimeWarning,
                stacklevel=3,
            )
            continue
        pm.register(plugin, name=ep.name)


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, created (and entry points loaded) on first use."""
    global _manager
    with _lock:
        if _manager is None:
            pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
            pm.add_hookspecs(hookspecs)
            if os.environ.get(DISABLE_AUTOLOAD_ENV, "") not in ("1", "true", "yes"):
                _load_entry_points(pm)
            pm.check_pending()
            _manager = pm
        return _manager


def reload_plugins() -> pluggy.PluginManager:
    """Forget the manager (and run-time registrations) and load the entry points again."""
    global _manager
    with _lock:
        _manager = None
    return get_plugin_manager()


def register(plugin: Any, name: str | None = None) -> str:
    """Register a plugin (a module or object with ``@hookimpl`` functions) at run time."""
    pm = get_plugin_manager()
    registered = pm.register(plugin, name=name)
    if registered is None:
        raise RegistrationError(f"plugin {name or plugin!r} is already registered or blocked")
    pm.check_pending()
    return registered


def unregister(plugin: Any = None, name: str | None = None) -> None:
    """Remove a run-time or entry-point plugin."""
    get_plugin_manager().unregister(plugin=plugin, name=name)


def list_adapters() -> list[AdapterInfo]:
    """Every adapter the registered plugins describe, sorted by name."""
    infos: list[AdapterInfo] = []
    for answer in get_plugin_manager().hook.pns_adapter_info():
        infos.extend(answer if isinstance(answer, (list, tuple)) else [answer])
    return sorted(infos, key=lambda info: info.name)


def _how_to() -> str:
    return (
        "Write a PnSAdapter for it and register a plugin with a `pns_get_adapter(model)` hook, either at "
        "run time with pns_plugin.register(plugin) or through an entry point in your pyproject.toml:\n"
        '    [project.entry-points.pns_plugin]\n    my_backbone = "my_package.pns_adapter"\n'
        "(see 'Writing an adapter' in the pns_plugin docs, docs/adapters.md)."
    )


def find_adapter(model: Any, name: str | None = None) -> PnSAdapter:
    """The adapter that claims ``model`` (or the one called ``name``); a clear error otherwise."""
    pm = get_plugin_manager()
    names = [info.name for info in list_adapters()]
    if name is not None:
        for info in list_adapters():
            if info.name == name and info.factory is not None:
                return info.factory()
        raise UnknownModelError(f"no adapter named {name!r}; registered adapters: {names or 'none'}")
    adapter = pm.hook.pns_get_adapter(model=model)
    if adapter is None:
        raise UnknownModelError(
            f"no PnS adapter claims a model of type {type(model).__module__}.{type(model).__qualname__}. "
            f"Registered adapters: {', '.join(names) if names else 'none'}. " + _how_to()
        )
    if not isinstance(adapter, PnSAdapter):
        raise AdapterError(f"pns_get_adapter returned {type(adapter).__name__}, expected a PnSAdapter instance")
    return adapter
