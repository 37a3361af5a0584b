"""Trajectory-prediction backbones (GATraj, LAformer) usable with or without PnS."""
