"""PnS adapters for the bundled backbones, registered through the ``pns_plugin`` entry-point group."""
