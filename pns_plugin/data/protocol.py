"""Protocol cards: a self-describing record of exactly which data a number was computed on.

A :class:`ProtocolCard` names the dataset, protocol, split, the files (with sha256 and frame step),
the window / agent counts, the window lengths and the best-of-K rule, so that every reported metric
can be traced back to its test set. The evaluator fills in ``best_of_k_rule`` and ``k``.
"""

from __future__ import annotations

import json
import os
import pathlib
from dataclasses import asdict, dataclass, field

from pns_plugin.data.cache import FORMAT_VERSION
from pns_plugin.data.windows import WindowSet

__all__ = [
    "ProtocolCard",
    "card_for",
    "BEST_OF_K_PER_AGENT",
    "BEST_OF_K_PER_SCENE",
    "DT_SECONDS",
    "GATRAJ_REFERENCE_COUNTS",
    "NOTE_GATRAJ_RANDOM_WINDOW",
    "NOTE_GATRAJ_TRAIN_DUPLICATES",
    "NOTE_SGAN_ETH_STEP",
    "NOTE_SRLSTM_CHANNELS",
]

#: GATraj's best-of-K rule (``mdn_loss`` + ``L2forTest``): modes chosen per agent, separately for ADE and FDE.
BEST_OF_K_PER_AGENT = "per-agent, ADE and FDE minimised independently (GATraj)"
#: Social-GAN's ``evaluate_helper``: one mode chosen per scene, jointly for all its agents.
BEST_OF_K_PER_SCENE = "per-scene joint"
#: Seconds between two samples (2.5 Hz) on every file, except the Social-GAN ETH caveat below.
DT_SECONDS = 0.4

#: GATraj test sets (SR-LSTM files, GATraj protocol): subset -> (windows, agent-windows).
GATRAJ_REFERENCE_COUNTS = {
    "eth": (904, 2614),
    "hotel": (413, 1075),
    "zara1": (705, 2356),
    "zara2": (998, 5910),
    "univ": (947, 24334),
}

NOTE_GATRAJ_RANDOM_WINDOW = (
    "GATraj's loader drops one randomly chosen window from both train and test "
    "(train_index = data_index[:, int(n*val_fraction)+1:] with val_fraction=0); this quirk is NOT "
    "reproduced: every valid window is kept, so the test counts are the full 904/413/705/998/947."
)
NOTE_GATRAJ_TRAIN_DUPLICATES = (
    "GATraj appends the first batch_size shuffled training windows again as duplicates and replays one "
    "fixed batch order every epoch; neither is reproduced here (the batch sampler reshuffles per epoch)."
)
NOTE_SGAN_ETH_STEP = (
    "ETH step caveat: the Social-GAN biwi_eth file puts ETH on a 10-frame grid although the original "
    "annotation interval (0.4 s) is 6 frames, so one step of that file spans about 0.67 s "
    "(median step 0.98 m vs 0.59 m in the SR-LSTM file); published SGAN-split ETH numbers use it as-is."
)
NOTE_SRLSTM_CHANNELS = (
    "SR-LSTM true_pos_.csv: (x, y) = (row 2, row 3), which equals Social-GAN's (x, y). GATraj's code "
    "calls row 2 'y' and row 3 'x' and feeds row 3 as channel 0; swap the channels only to load the "
    "released GATraj weights."
)


@dataclass
class ProtocolCard:
    """What a set of windows is, in enough detail to reproduce it.

    Attributes:
        dataset: e.g. ``"eth_ucy"``.
        protocol: ``"gatraj"`` (SR-LSTM files, leave-one-out, train on all other files whole) or
            ``"sgan"`` (Social-GAN txt split).
        subset: held-out scene (``eth``, ``hotel``, ``zara1``, ``zara2``, ``univ``).
        split: ``train``, ``val`` or ``test``.
        format_version: the window-extraction / cache format version.
        files: one dict per file: ``path`` (relative to the data root when possible), ``name``,
            ``sha256``, ``skip`` (frame-id step), ``windows``, ``agents``.
        num_windows, num_agents, num_single_agent_windows: counts over the whole split.
        obs_len, pred_len: observed and predicted steps.
        dt: seconds per step (0.4).
        min_agents: smallest window size kept (1 keeps single-agent windows).
        best_of_k_rule: filled by the evaluator, :data:`BEST_OF_K_PER_AGENT` or :data:`BEST_OF_K_PER_SCENE`.
        k: number of modes of best-of-K (e.g. 20), filled by the evaluator.
        notes: free-text caveats.
    """

    dataset: str
    protocol: str
    subset: str
    split: str
    format_version: int
    files: list[dict]
    num_windows: int
    num_agents: int
    num_single_agent_windows: int
    obs_len: int
    pred_len: int
    dt: float = DT_SECONDS
    min_agents: int = 1
    best_of_k_rule: str | None = None
    k: int | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def skips(self) -> dict[str, int]:
        """File name -> frame-id step."""
        return {f["name"]: int(f["skip"]) for f in self.files}

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ProtocolCard:
        return cls(**data)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ProtocolCard:
        with open(path, encoding="utf-8") as fh:
            return cls.from_dict(json.load(fh))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False)

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the card as JSON, atomically (temporary file in the same folder + ``os.replace``)."""
        from pns_plugin.utils.atomic import atomic_write_bytes

        path = pathlib.Path(path)
        atomic_write_bytes(path, (self.to_json() + "\n").encode("utf-8"))
        return path

    def to_markdown(self) -> str:
        """A human-readable summary (a heading, a key/value table, a file table and the notes)."""
        rule = self.best_of_k_rule or "(set by the evaluator)"
        k = "(set by the evaluator)" if self.k is None else str(self.k)
        lines = [
            f"### {self.dataset} / {self.protocol} / {self.subset} / {self.split}",
            "",
            "| field | value |",
            "|---|---|",
            f"| dataset | {self.dataset} |",
            f"| protocol | {self.protocol} |",
            f"| subset | {self.subset} |",
            f"| split | {self.split} |",
            f"| format version | {self.format_version} |",
            f"| windows | {self.num_windows} |",
            f"| agents (agent-windows) | {self.num_agents} |",
            f"| single-agent windows | {self.num_single_agent_windows} |",
            f"| min agents per window | {self.min_agents} |",
            f"| obs / pred steps | {self.obs_len} / {self.pred_len} |",
            f"| dt | {self.dt} s |",
            f"| best-of-K rule | {rule} |",
            f"| K | {k} |",
            "",
            "| file | skip | windows | agents | sha256 |",
            "|---|---:|---:|---:|---|",
        ]
        for f in self.files:
            lines.append(
                f"| `{f['path']}` | {f['skip']} | {f['windows']} | {f['agents']} | `{f['sha256']}` |"
            )
        if self.notes:
            lines += ["", "Notes:", ""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def _rel(path: str, root: str | os.PathLike | None) -> str:
    if root is None:
        return path
    try:
        return pathlib.Path(path).resolve().relative_to(pathlib.Path(root).resolve()).as_posix()
    except ValueError:
        return path


def card_for(
    windows: WindowSet,
    *,
    protocol: str,
    subset: str,
    split: str,
    dataset: str = "eth_ucy",
    best_of_k_rule: str | None = None,
    k: int | None = None,
    notes: list[str] | None = None,
    data_root: str | os.PathLike | None = None,
    dt: float = DT_SECONDS,
    val_fraction: float | None = None,
) -> ProtocolCard:
    """Build the card of ``windows``; the standard caveats are added to ``notes`` automatically.

    ``val_fraction``: the GATraj protocol with a carved validation split (``DataSpec.val_fraction``).

    File paths are stored relative to ``data_root`` when given (so cards are portable).
    """
    per_file = windows.per_file_counts()
    files = [
        {
            "path": _rel(path, data_root),
            "name": name,
            "sha256": sha,
            "skip": int(skip),
            "windows": nw,
            "agents": na,
        }
        for path, name, sha, skip, (nw, na) in zip(
            windows.files, windows.file_names, windows.file_sha256, windows.skips, per_file
        )
    ]
    auto: list[str] = []
    if protocol == "gatraj":
        if val_fraction is None:
            train_rule = "train = all other files whole, no validation split"
        else:
            train_rule = (f"train = the first {1 - val_fraction:.0%} of every other file's frames, val = the last "
                          f"{val_fraction:.0%} (ours: carved so that checkpoints are selected without the test "
                          "scene; no window crosses the cut), test unchanged")
        auto.append(
            f"GATraj protocol: SR-LSTM true_pos_.csv files, leave-one-scene-out; {train_rule}; every annotated "
            "frame starts a window (stride 1); only complete "
            f"{windows.seq_len}-sample tracks; skip 6 for ETH (eth/univ), 10 elsewhere."
        )
        auto.append(NOTE_GATRAJ_RANDOM_WINDOW)
        if split == "train":
            auto.append(NOTE_GATRAJ_TRAIN_DUPLICATES)
    if any(p.endswith(".csv") for p in windows.files):
        auto.append(NOTE_SRLSTM_CHANNELS)
    if any(os.path.basename(p).startswith("biwi_eth") for p in windows.files):
        auto.append(NOTE_SGAN_ETH_STEP)
    if windows.min_agents <= 1:
        auto.append("Single-agent windows are kept (GATraj); Social-GAN's loader drops them (min_agents=2).")
    else:
        auto.append(f"Windows with fewer than {windows.min_agents} agents are dropped.")
    all_notes = auto + [n for n in (notes or []) if n not in auto]
    return ProtocolCard(
        dataset=dataset,
        protocol=protocol,
        subset=subset,
        split=split,
        format_version=FORMAT_VERSION,
        files=files,
        num_windows=windows.num_windows,
        num_agents=windows.num_agents,
        num_single_agent_windows=windows.num_single_agent_windows,
        obs_len=windows.obs_len,
        pred_len=windows.pred_len,
        dt=dt,
        min_agents=windows.min_agents,
        best_of_k_rule=best_of_k_rule,
        k=k,
        notes=all_notes,
    )
