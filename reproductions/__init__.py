"""One reproduction script per table of the PnS paper (``pns reproduce N|all``, ``python -m pns_reproductions.tableN``).

The paper's numbers live in :mod:`pns_reproductions.paper_numbers`; the shared machinery in one module per
idea (see :mod:`pns_reproductions.common`, which gathers their public names); effects with confidence
intervals in :mod:`pns_reproductions.effects`; the GPU campaign in :mod:`pns_reproductions.campaign`;
``pns reproduce`` dispatches through :func:`pns_reproductions.runner.main`.
"""

__all__ = ["paper_numbers", "common", "runner", "effects", "campaign"]
