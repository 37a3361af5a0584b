"""One reproduction script per table of the PnS paper (``python -m reproductions.tableN`` / ``pns reproduce N|all``).

The paper's numbers live in :mod:`reproductions.paper_numbers`; shared flags, cached runs and the
Markdown/JSON reports in :mod:`reproductions.common`; ``pns reproduce`` dispatches through
:func:`reproductions.runner.main`.
"""

__all__ = ["paper_numbers", "common", "runner"]
