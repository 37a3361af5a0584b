"""The PnS paper's tables as experiment specs (``specs/table<N>.toml``) on :mod:`pns_plugin.experiments`.

``pns reproduce N|all`` (:mod:`pns_reproductions.runner`) runs a table's spec; the paper's numbers are in each spec's
``[paper]``; what is bespoke in a table's report is in :mod:`pns_reproductions.hooks`; the numerics fingerprint, the
record checks, the probes and the shipped checkpoints have a module each.
"""

__all__ = ["tables", "hooks", "runner"]
