"""Datasets, readers and batch containers for pns_plugin."""
