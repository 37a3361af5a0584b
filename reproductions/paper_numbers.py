"""The PnS paper's numbers (Liu, Cheng & Yang, ICCV'23 workshops), as data, cited by table, row and column.

Every value the reproduction scripts print in a "paper" column comes from :data:`TABLES` through
:func:`paper`; no script holds a paper number in its own logic. ``None`` is a cell the paper leaves
empty ("-"). Metric keys use the package's names: ``minADE_20``, ``minFDE_20`` (ETH/UCY, best of 20),
``minADE_5`` / ``minADE_10`` / ``minFDE_5`` / ``minFDE_10`` / ``minFDE_1`` (nuScenes); ETH/UCY
columns are ``"<subset>:<metric>"`` with subsets ``eth, hotel, univ, zara1, zara2`` (the paper's
*Eth, Hotel, Uni, Zara1, Zara2*). Table 9's ``params`` are the paper's rounded "377K" / "482K" and
``time_ms`` its milliseconds.

Source: ``paper/pns_paper.tex`` (main Tables 1-8, appendix Tables 9-10).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["PaperNumber", "TableInfo", "TABLES", "paper", "table", "ETH_UCY_SUBSETS", "PAPER_INCONSISTENCIES"]

#: ETH/UCY subsets in the paper's column order (``univ`` is the paper's "Uni").
ETH_UCY_SUBSETS = ("eth", "hotel", "univ", "zara1", "zara2")
_PAPER_SUBSET_NAME = {"eth": "Eth", "hotel": "Hotel", "univ": "Uni", "zara1": "Zara1", "zara2": "Zara2"}


@dataclass(frozen=True)
class PaperNumber:
    """One cell of one of the paper's tables."""

    table: int
    row: str
    metric: str
    value: float | None
    column: str = ""

    @property
    def source(self) -> str:
        """``"Table 2, row LAformer+PnS, column mADE_5"``."""
        return f"Table {self.table}, row {self.row}, column {self.column or self.metric}"


@dataclass(frozen=True)
class TableInfo:
    """One table of the paper: caption, the dataset/protocol it states, its rows and cells.

    ``rows`` maps the paper's row label to ``{metric key: value}``; ``columns`` maps a metric key to the
    paper's own column heading; ``row_notes`` carries, for quoted literature rows, the protocol as far
    as the paper states it.
    """

    number: int
    caption: str
    dataset: str
    protocol: str
    columns: dict[str, str]
    rows: dict[str, dict[str, float | None]]
    row_notes: dict[str, str] = field(default_factory=dict)


def _eth(ade_fde: dict[str, tuple[float | None, float | None]]) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for subset in ETH_UCY_SUBSETS:
        ade, fde = ade_fde[subset]
        out[f"{subset}:minADE_20"] = ade
        out[f"{subset}:minFDE_20"] = fde
    return out


def _eth_columns(suffix: str = "20") -> dict[str, str]:
    cols = {}
    for s in ETH_UCY_SUBSETS:
        cols[f"{s}:minADE_{suffix}"] = f"{_PAPER_SUBSET_NAME[s]} mADE_{suffix}"
        cols[f"{s}:minFDE_{suffix}"] = f"{_PAPER_SUBSET_NAME[s]} mFDE_{suffix}"
    return cols


_ETH_PROTOCOL = ("ETH/UCY leave-one-out, down-sampled to 2.5 Hz, 3.2 s observed (8 steps) and 4.8 s predicted "
                 "(12 steps), best of 20 (paper Sec. 4.1)")
_NUSC_PROTOCOL = ("nuScenes at 2 Hz, 2 s observed and 6 s predicted, K = 5 or 10 modes (paper Sec. 4.1); "
                  "LAformer hidden size as the original")
_QUOTED_ETH = ("quoted from the PnS paper's Table 3; the PnS paper does not state this method's split files or "
               "best-of-K rule beyond the common ETH/UCY protocol (leave-one-out, 8 -> 12 steps, best of 20)")
_QUOTED_NUSC = ("quoted from the PnS paper's Table 4 (nuScenes test set as the paper states; the paper says all "
                "models use the same input data)")

TABLES: dict[int, TableInfo] = {
    1: TableInfo(
        1, "Quantitative results on ETH/UCY measured by mADE_20/mFDE_20.", "ETH/UCY", _ETH_PROTOCOL,
        _eth_columns(),
        {
            "GATraj": _eth({"eth": (0.26, 0.42), "hotel": (0.10, 0.15), "univ": (0.21, 0.38),
                            "zara1": (0.16, 0.28), "zara2": (0.12, 0.21)}),
            "GATraj+PnS": _eth({"eth": (0.26, 0.40), "hotel": (0.10, 0.15), "univ": (0.21, 0.37),
                                "zara1": (0.16, 0.28), "zara2": (0.11, 0.20)}),
            # percent, as printed ("-" = no improvement printed)
            "Improvement": _eth({"eth": (None, 4.7), "hotel": (None, None), "univ": (None, 2.6),
                                 "zara1": (None, None), "zara2": (8.3, 4.8)}),
        },
    ),
    2: TableInfo(
        2, "The results on the nuScenes test set.", "nuScenes", _NUSC_PROTOCOL,
        {"minADE_5": "mADE_5", "minADE_10": "mADE_10"},
        {
            "LAformer": {"minADE_5": 1.57, "minADE_10": 1.32},
            "LAformer+PnS": {"minADE_5": 1.49, "minADE_10": 1.19},
            "Improvement (PnS, map-free)": {"minADE_5": 5.1, "minADE_10": 9.8},
            "LAformer+HD": {"minADE_5": 1.19, "minADE_10": 0.93},
            "LAformer+HD+PnS": {"minADE_5": 1.20, "minADE_10": 0.93},
            "Improvement (PnS, with HD)": {"minADE_5": -0.8, "minADE_10": None},
        },
    ),
    3: TableInfo(
        3, "The comparison on the ETH/UCY datasets measured by ADE_20/FDE_20.", "ETH/UCY", _ETH_PROTOCOL,
        _eth_columns(),
        {
            "Social-GAN": _eth({"eth": (0.81, 1.52), "hotel": (0.72, 1.61), "univ": (0.60, 1.26),
                                "zara1": (0.34, 0.69), "zara2": (0.42, 0.84)}),
            "Trajectron++": _eth({"eth": (0.67, 1.18), "hotel": (0.18, 0.28), "univ": (0.30, 0.54),
                                  "zara1": (0.25, 0.41), "zara2": (0.18, 0.32)}),
            "STAR": _eth({"eth": (0.36, 0.65), "hotel": (0.17, 0.36), "univ": (0.31, 0.62),
                          "zara1": (0.26, 0.55), "zara2": (0.22, 0.46)}),
            "AgentFormer": _eth({"eth": (0.45, 0.75), "hotel": (0.14, 0.22), "univ": (0.25, 0.45),
                                 "zara1": (0.18, 0.30), "zara2": (0.14, 0.24)}),
            "MID": _eth({"eth": (0.39, 0.66), "hotel": (0.13, 0.22), "univ": (0.22, 0.45),
                         "zara1": (0.17, 0.30), "zara2": (0.13, 0.27)}),
            "LB-EBM": _eth({"eth": (0.30, 0.52), "hotel": (0.13, 0.20), "univ": (0.27, 0.52),
                            "zara1": (0.20, 0.37), "zara2": (0.15, 0.29)}),
            "PCCSNet": _eth({"eth": (0.28, 0.54), "hotel": (0.11, 0.19), "univ": (0.29, 0.60),
                             "zara1": (0.21, 0.44), "zara2": (0.15, 0.34)}),
            "GP-Graph": _eth({"eth": (0.43, 0.63), "hotel": (0.18, 0.30), "univ": (0.24, 0.42),
                              "zara1": (0.17, 0.31), "zara2": (0.15, 0.29)}),
            "MemoNet": _eth({"eth": (0.40, 0.61), "hotel": (0.11, 0.17), "univ": (0.24, 0.43),
                             "zara1": (0.18, 0.32), "zara2": (0.14, 0.24)}),
            "SHENet": _eth({"eth": (0.41, 0.61), "hotel": (0.13, 0.20), "univ": (0.25, 0.43),
                            "zara1": (0.21, 0.32), "zara2": (0.15, 0.26)}),
            "LED": _eth({"eth": (0.39, 0.58), "hotel": (0.11, 0.17), "univ": (0.26, 0.43),
                         "zara1": (0.18, 0.26), "zara2": (0.13, 0.22)}),
            "GATraj+PnS": _eth({"eth": (0.26, 0.40), "hotel": (0.10, 0.15), "univ": (0.21, 0.37),
                                "zara1": (0.16, 0.28), "zara2": (0.11, 0.20)}),
        },
        row_notes={name: _QUOTED_ETH for name in (
            "Social-GAN", "Trajectron++", "STAR", "AgentFormer", "MID", "LB-EBM", "PCCSNet", "GP-Graph", "MemoNet",
            "SHENet", "LED")},
    ),
    4: TableInfo(
        4, "The prediction comparison on the nuScenes test set.", "nuScenes", _NUSC_PROTOCOL,
        {"minADE_5": "mADE_5", "minADE_10": "mADE_10", "minFDE_1": "mFDE_1"},
        {
            "AgentFormer": {"minADE_5": 1.97, "minADE_10": 1.58, "minFDE_1": None},
            "SG-Net": {"minADE_5": 1.86, "minADE_10": 1.40, "minFDE_1": None},
            "LAformer+PnS": {"minADE_5": 1.49, "minADE_10": 1.19, "minFDE_1": 8.08},
            "P2T+LBA+HD": {"minADE_5": None, "minADE_10": 1.08, "minFDE_1": 9.25},
            "LaneGCN+LBA+HD": {"minADE_5": None, "minADE_10": 0.95, "minFDE_1": 6.78},
            "LAformer+PnS+HD": {"minADE_5": 1.20, "minADE_10": 0.93, "minFDE_1": 6.99},
        },
        row_notes={
            "AgentFormer": _QUOTED_NUSC + "; map-free (trajectories only)",
            "SG-Net": _QUOTED_NUSC + "; map-free (trajectories only)",
            "P2T+LBA+HD": _QUOTED_NUSC + "; HD map + pre-accumulated historical trajectories (LBA)",
            "LaneGCN+LBA+HD": _QUOTED_NUSC + "; HD map + pre-accumulated historical trajectories (LBA)",
        },
    ),
    5: TableInfo(
        5, "Ablation study on PnS (PT = predecessor tracing).", "nuScenes",
        _NUSC_PROTOCOL + "; ablations on the train-val split (Sec. 4.3)",
        {"minADE_5": "mADE_5", "minFDE_5": "mFDE_5", "minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
        {
            "PT on": {"minADE_5": 1.49, "minFDE_5": 3.10, "minADE_10": 1.19, "minFDE_10": 2.24},
            "PT off": {"minADE_5": 1.57, "minFDE_5": 3.28, "minADE_10": 1.32, "minFDE_10": 2.63},
        },
    ),
    6: TableInfo(
        6, "The number of top predecessors.", "nuScenes", _NUSC_PROTOCOL + "; train-val split",
        {"minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
        {
            "k=1": {"minADE_10": 1.19, "minFDE_10": 2.27},
            "k=2": {"minADE_10": 1.19, "minFDE_10": 2.24},
            "k=3": {"minADE_10": 1.21, "minFDE_10": 2.32},
        },
    ),
    7: TableInfo(
        7, "Distance metric for predecessor identification.", "nuScenes", _NUSC_PROTOCOL + "; train-val split",
        {"minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
        {
            "L1": {"minADE_10": 1.24, "minFDE_10": 2.43},
            "L2": {"minADE_10": 1.22, "minFDE_10": 2.36},
        },
    ),
    8: TableInfo(
        8, "Sensitivity analysis of lambda in the objective function.", "nuScenes",
        _NUSC_PROTOCOL + "; train-val split",
        {"minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
        {
            "lambda=0.1": {"minADE_10": 1.25, "minFDE_10": 2.45},
            "lambda=0.5": {"minADE_10": 1.22, "minFDE_10": 2.36},
            "lambda=1": {"minADE_10": 1.28, "minFDE_10": 2.53},
        },
    ),
    9: TableInfo(
        9, "Model size and inference speed.", "nuScenes",
        "8x RTX 3090 training; inference device and timing method not stated; 'batch size' = agents (text: "
        "'22 ms for 12 agents and 95 ms for 32 agents')",
        {"params": "#Params", "time_ms": "Time (ms)"},
        {
            "LAformer+PnS, batch 32": {"params": 377_000, "time_ms": 95.0},
            "LAformer+PnS, batch 12": {"params": 377_000, "time_ms": 22.0},
            "LAformer+HD, batch 12": {"params": 482_000, "time_ms": 82.0},
            "LAformer+HD, batch 32": {"params": 482_000, "time_ms": 215.0},
        },
    ),
    10: TableInfo(
        10, "Thresholding the distance (20 m, L2) and heading angle ([-90, 90] deg) for candidate predecessors.",
        "nuScenes", _NUSC_PROTOCOL + "; train-val split",
        {"minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
        {
            "no threshold": {"minADE_10": 1.21, "minFDE_10": 2.32},
            "threshold": {"minADE_10": 1.21, "minFDE_10": 2.34},
        },
    ),
}

#: Places where the paper's own numbers disagree with each other or with its text (reported, not fixed).
PAPER_INCONSISTENCIES: dict[int, list[str]] = {
    1: ["Eth mFDE_20 improvement is printed as 4.7 %, but (0.42 - 0.40) / 0.42 = 4.8 %."],
    2: ["Table 2 (test set) and Table 5 (ablation, said to be on the train-val split) print identical numbers "
        "for LAformer / LAformer+PnS."],
    5: ["The default configuration (K = 2, L2, lambda = 0.5, no threshold) appears in Tables 5, 6, 7, 8 and 10 "
        "with different values: 1.19/2.24 (Tables 5, 6), 1.22/2.36 (Tables 7, 8), 1.21/2.32 (Table 10, equal to "
        "Table 6's k = 3 row): the ablation tables are not from one run."],
    7: ["Table 7's L2 row (the default, 1.22/2.36) differs from Table 6's k = 2 default (1.19/2.24)."],
    8: ["Table 8's lambda = 0.5 row (the default, 1.22/2.36) differs from Table 6's k = 2 default (1.19/2.24)."],
    9: ["The text calls 22 ms / 95 ms 'faster than the data sampling rate of nuScenes (10 Hz)'; nuScenes "
        "annotations are at 2 Hz (the paper's own Sec. 4.1)."],
    10: ["Table 10's unthresholded row (1.21/2.32) equals Table 6's k = 3 row, not its k = 2 default."],
}


def table(number: int) -> TableInfo:
    """The :class:`TableInfo` of one of the paper's tables (1-10)."""
    if number not in TABLES:
        raise KeyError(f"the paper has Tables 1-10, not {number!r}")
    return TABLES[number]


def paper(number: int, row: str, metric: str) -> PaperNumber:
    """One cell: ``paper(2, "LAformer+PnS", "minADE_5").value == 1.49``; ``.source`` cites it."""
    info = table(number)
    if row not in info.rows:
        raise KeyError(f"Table {number} has rows {list(info.rows)}, not {row!r}")
    cells = info.rows[row]
    if metric not in cells:
        raise KeyError(f"Table {number}, row {row!r} has columns {list(cells)}, not {metric!r}")
    return PaperNumber(number, row, metric, cells[metric], info.columns.get(metric, metric))
