"""One reproduction script per table of the PnS paper (``python -m pns_reproductions.tableN`` / ``pns reproduce N|all``).

The paper's numbers live in :mod:`pns_reproductions.paper_numbers`; shared flags, cached runs and the
Markdown/JSON reports in :mod:`pns_reproductions.common`; ``pns reproduce`` dispatches through
:func:`pns_reproductions.runner.main`.
"""

__all__ = ["paper_numbers", "common", "runner"]
