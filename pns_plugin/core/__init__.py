"""The PnS math (Eq. 1-9): candidate edges, segment ops, tracer, top-K aggregation, labels, loss, ``PnSModule``.

Imports only torch, numpy, the standard library and itself; everything else in the package sits above it.
"""
