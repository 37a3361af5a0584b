"""What is bespoke in the paper's tables, beside their specs: how each dataset is described and checked, the cards'
extra fields, Table 2's share of the map's gain, Table 3's quoted literature, Table 4's nuScenes groups and Table
9's timing. Each class is a :class:`~pns_plugin.experiments.runner.Hooks` a spec names (``[experiment] hooks``)."""

from __future__ import annotations

import functools
import statistics
from pathlib import Path
from typing import Any

from pns_plugin.experiments import stats
from pns_plugin.experiments.runner import BlockData, Hooks, Measurement, Row, Status, fmt
from pns_plugin.experiments.spec import _toml

__all__ = ["Paper", "Vehicle", "Table1", "Table2", "Table3", "Table4", "Table9", "DATASETS"]

#: LAformer's differences from the official code, on every vehicle card.
LAFORMER_DIFFERENCES = (
    "K = 5 numbers from the 10-mode model's 5 most probable modes unless --mode-models separate "
    "(official: a separately trained 5-mode model)",
    "the 10-mode model trains on the 5-mode schedule (official K = 10: 100 epochs, x0.5 every 10)",
    "no stage-two refinement unless asked (the released official checkpoints are stage-two models)",
    "headings averaged on the circle (the official code takes the arithmetic mean; a documented bug fix)",
)
NO_DATA_ROOT = "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"


@functools.cache
def _datasets() -> dict[str, Any]:
    return _toml(Path(__file__).resolve().parent / "specs" / "datasets.toml")["datasets"]


DATASETS = _datasets


class Paper(Hooks):
    """Every paper table: the root, the report's ``ours`` and the notes of its spec."""

    @property
    def root(self) -> Path | None:
        root = self.runner.params.data_root
        return Path(root) if root else None

    @property
    def texts(self) -> dict[str, Any]:
        return self.runner.experiment.texts

    def setup(self) -> dict[str, Any]:
        return {"ours": self.texts.get("ours", "")}

    def notes(self) -> list[str]:
        return list(self.texts.get("notes", [])) + list(self.texts.get("notes_after", []))

    def k_rule(self, one: bool = True) -> str:
        if "separate" in self.runner.params.modes:
            return ("K = 10 from a 10-mode model, K = 5 and K = 1 from a separately trained 5-mode model" if one else
                    "K = 10 from a 10-mode model, K = 5 from a separate 5-mode model")
        return ("K = 10: all 10 modes; K = 5: the 5 most probable of the same 10-mode model"
                + ("; K = 1: the most probable mode" if one else ""))


def target_parts(targets: str = "focal", moving: float | None = None) -> list[str]:
    """The training-target rule in words, one part per option off its default (focal, no displacement filter)."""
    parts = []
    if targets == "all":
        parts.append("every fully observed vehicle a training target")
    if moving is not None:
        parts.append(f"training targets moving >= {moving:g} m over the future")
    return parts


class Vehicle(Paper):
    """The vehicle ablation tables (5-8, 10): one of the vehicle datasets, LAformer at K = 10, 5, 1."""

    def missing(self, key: str, maps: bool = False) -> str | None:
        """``None`` when ``key``'s data (and with ``maps`` its map) is under the root, else the not-run reason."""
        d, root = _datasets()[key], self.root
        if root is None:
            return NO_DATA_ROOT
        if d.get("folders") and not any((root / f).is_dir() for f in d["folders"]):
            if key == "nuscenes":
                return _datasets()["no_nuscenes"] + f" ({root / d['folders'][0]} missing)"
            return f"not run: {d['title']} ({' or '.join(d['folders'])}) not under the data root {root}"
        if maps and d.get("map_folders") and not any((root / f).is_dir() for f in d["map_folders"]):
            return (f"not run: the {d.get('map_label', 'HD')} of {key} ({' or '.join(d['map_folders'])}) is not under "
                    f"the data root {root}")
        return None

    def block_data(self, block) -> BlockData:
        key, root, options = block.name, self.root, self.runner.options_of(block)
        if root is None:
            return BlockData(NO_DATA_ROOT, key)
        if key == "nuscenes":
            version = options.get("nuscenes_version", "v1.0-trainval")
            if not (root / version).is_dir():
                return BlockData(_datasets()["no_nuscenes"] + f" ({root / version} missing)", "nuScenes")
            return BlockData(None, f"nuScenes {version} (train -> val), 5 + 12 points at 2 Hz")
        if key != "argoverse1":
            d = _datasets()[key]
            reason = self.missing(key)
            small = _datasets()["small_data"].split(":")[0]
            return BlockData(reason, d["title"]) if reason else BlockData(None, f"{d['title']} ({small})", True)
        if not (root / "argoverse1_forecasting_subset" / "data").is_dir():
            return BlockData(f"not run: Argoverse 1 (argoverse1_forecasting_subset/data) not under {root}",
                             "Argoverse 1")
        rate = options.get("rate_hz", 2)
        desc = f"Argoverse 1 at {rate} Hz ({'5 + 6' if rate == 2 else '20 + 30'} points)"
        parts = target_parts(options.get("targets", "focal"), options.get("min_target_displacement"))
        if options.get("targets") == "all":
            parts[0] += " (evaluation on the AGENT)"
        return BlockData(None, desc + "".join(", " + part for part in parts), True)

    def card(self, block, arm, form, job) -> dict[str, Any]:
        use_map = bool(job.spec.kwargs.get("use_map"))
        return {**self.block_card(block), "pns_config": job.spec.pns,
                "mode_models": "separate" if "separate" in self.runner.params.modes else "shared",
                "map": (f"{job.data.map} (use_map)" if use_map else
                        "none (map-free model: no lane module; lanes in the batch are never read)"),
                "baseline": "LAformer defaults (already the official loss and optimiser); differences from the "
                            "official code: " + "; ".join(LAFORMER_DIFFERENCES)}

    def carved_split(self, block) -> str | None:
        """The carved validation split's line when the block's recipe uses it (``val_scenes = "carved"``)."""
        if self.runner.options_of(block).get("val_scenes") != "carved":
            return None
        from pns_plugin.data.vehicle.nuscenes_scenarionet import CARVED_VAL_SCENES

        return (f"split (a deviation from the official one): val = {', '.join(CARVED_VAL_SCENES)}, held out whole "
                "from mini_train for validation selection; train = the other mini_train scenes; test = mini_val")

    def block_card(self, block) -> dict[str, Any]:
        carved = self.carved_split(block)
        return {"carved_split": carved} if carved else {}

    def row_reason(self, block, arm, form, error) -> str:
        if "--use-map needs a map" in str(error):
            return _datasets()["no_hd_map_av1"] if block.name == "argoverse1" else (
                f"not run: no map in this data ({block.name} with map=None)")
        return super().row_reason(block, arm, form, error)

    def protocol(self, key: str | None) -> str:
        if key is None:
            return "-"
        if key == "argoverse1":
            return _datasets()["protocol_av1"]
        return _datasets()[key]["protocol"] + "."

    def setup(self) -> dict[str, Any]:
        block = self.runner.selected_blocks()[0]
        data = self.block_data(block)
        protocol = self.protocol(None if data.missing else block.name)
        return {**super().setup(), "dataset": data.description,
                "protocol": f"{protocol} Modes: {self.k_rule()}; best-of-K per agent. "
                            f"Paper: {self.runner.paper.protocol}."}


# ---------------------------------------------------------------------------------------------------- Table 1
class Table1(Paper):
    """GATraj vs GATraj+PnS on every ETH/UCY subset (each a block), with the published GATraj baseline."""

    BASELINE = ("published GATraj: official attention, official loss reduction (loss_reduction='official': Laplace "
                "NLL averaged over agents x steps x (x, y))")

    def standin(self) -> bool:
        return bool(getattr(self.runner.args, "world_standin", False) and getattr(self.runner.args, "smoke", False))

    def block_data(self, block) -> BlockData:
        protocol = self.runner.params.options.get("protocol", "gatraj")
        if self.standin():
            return BlockData(None, f"world stand-in for {block.name} (smoke, NOT ETH/UCY)")
        folder = "eth_ucy_srlstm" if protocol == "gatraj" else "eth_ucy_sgan"
        missing = None
        if self.root is None:
            missing = NO_DATA_ROOT
        elif not (self.root / folder).is_dir():
            missing = f"not run: ETH/UCY ({folder}/) not available under the data root {self.root}"
        return BlockData(missing, f"eth_ucy/{block.name} ({protocol} protocol)")

    def card(self, block, arm, form, job) -> dict[str, Any]:
        published = job.spec.kwargs.get("published_attention")
        return {"baseline": self.BASELINE if published else "our fixed GATraj attention (not the published model)"}

    def setup(self) -> dict[str, Any]:
        protocol = self.runner.params.options.get("protocol", "gatraj")
        dataset = ("SMOKE: a tiny generated world stands in for every split (gatraj protocol labels only)"
                   if self.standin() else f"ETH/UCY, {protocol} protocol, leave-one-out, test scene = held-out subset")
        return {"ours": self.texts["ours"] + self.BASELINE, "dataset": dataset,
                "protocol": self.runner.paper.protocol + "; best-of-20 per agent (ADE and FDE minimised "
                                                         "independently)",
                "subsets": [b.name for b in self.runner.selected_blocks()]}


class Table3(Table1):
    """Table 3: the GATraj+PnS rows of Table 1 (the same runs) beside the literature, quoted from the paper."""

    def card(self, block, arm, form, job) -> dict[str, Any]:
        return {}

    def finish_rows(self, rows: list[Row]) -> list[Row]:
        paper = self.runner.paper
        quoted = [Row(name, paper, name, Status.QUOTED, note=note, in_main_table=False)
                  for name, note in paper.row_notes.items()]
        ours = sorted(rows, key=lambda r: (r.pns_form != "paper", [b.name for b in self.runner.experiment.blocks]
                                           .index(r.block)))
        return quoted + ours

    def setup(self) -> dict[str, Any]:
        protocol = self.runner.params.options.get("protocol", "gatraj")
        return {"ours": self.texts["ours"], "dataset": f"ETH/UCY, {protocol} protocol, leave-one-out",
                "subsets": [b.name for b in self.runner.selected_blocks()],
                "protocol": f"ours: best-of-20 per agent (ADE and FDE minimised independently), {protocol} protocol; "
                            "the literature rows are quoted with the protocol the paper states (see the quoted-rows "
                            "table)", "table1_results": "not reused (measured here or absent)"}

    def sections(self, report) -> list[tuple[str, str]]:
        names = {"eth": "Eth", "hotel": "Hotel", "univ": "Uni", "zara1": "Zara1", "zara2": "Zara2"}
        paper = self.runner.paper
        lines = ["| model | " + " | ".join(names.values()) + " | status / protocol |", "|---|" + "---|" * 6]
        for name, cells in paper.rows.items():
            vals = [f"{fmt(cells[f'{s}:minADE_20'], 2)}/{fmt(cells[f'{s}:minFDE_20'], 2)}" for s in names]
            status = paper.row_notes.get(name, "the paper's own row (GATraj+PnS)")
            lines.append(f"| {name} | " + " | ".join(vals) + f" | {status} |")
        ours = {r.block: r for r in report.rows if r.pns_form == "paper" and r.block}
        vals = []
        for s in names:
            m = ours[s].measurement if s in ours and ours[s].measured else None
            vals.append(f"{fmt(m.mean.get(f'{s}:minADE_20'), 2)}/{fmt(m.mean.get(f'{s}:minFDE_20'), 2)}" if m else
                        "not run")
        lines.append("| **GATraj+PnS (ours, measured)** | " + " | ".join(vals) + " | measured here (see cards) |")
        return [("Paper-style comparison (quoted rows and ours)", "\n".join(lines))]


# ---------------------------------------------------------------------------------------------------- Table 2
def recovered_share(base: list[float], with_pns: list[float], with_map: list[float]) -> dict[str, Any]:
    """Share (percent) of the map's gain that map-free PnS recovers, per seed (paired by position):
    ``100 · (base − pns) / (base − map)`` where the map's gain ``base − map > 0`` (``None`` for a seed without a
    positive gain). ``mean`` and ``ci95`` (paired t over the seeds with a share; ``None`` below 3 of them) are over
    those seeds; ``share_of_means`` is the same ratio of the seed means (over all seeds), for reference."""
    if not len(base) == len(with_pns) == len(with_map):
        raise ValueError(f"paired values need the same seeds, got {len(base)}, {len(with_pns)}, {len(with_map)}")
    map_gain = [b - m for b, m in zip(base, with_map)]
    pns_gain = [b - p for b, p in zip(base, with_pns)]
    shares = [100.0 * pg / mg if mg > 0 else None for pg, mg in zip(pns_gain, map_gain)]
    used = [s for s in shares if s is not None]
    ci = list(stats.paired_t_ci(used)[1:]) if len(used) >= 3 else None
    mean_gain = statistics.fmean(map_gain) if map_gain else 0.0
    of_means = 100.0 * statistics.fmean(pns_gain) / mean_gain if map_gain and mean_gain > 0 else None
    return {"map_gain": map_gain, "pns_gain": pns_gain, "share_percent": shares, "n": len(used),
            "seeds_without_map_gain": sum(s is None for s in shares), "mean_percent": statistics.fmean(used) if used
            else None, "ci95": ci, "share_of_means_percent": of_means}


class Table2(Vehicle):
    """Table 2: per dataset (a block) LAformer ± PnS ± its map, a group per dataset, the share of the map's gain."""

    def plan(self, key: str) -> dict[str, Any]:
        d = dict(_datasets()[key])
        version = self.runner.params.block_options.get("nuscenes", {}).get("nuscenes_version", "v1.0-trainval")
        if key == "nuscenes" and version != "v1.0-trainval":  # the devkit's mini tables: not the paper's data
            d.update(title=f"nuScenes {version} (nuscenes-devkit tables)", paper_data=False, folders=[version])
        return d

    def targets(self, key: str) -> tuple[str, float | None]:
        options = self.runner.options_of(next(b for b in self.runner.experiment.blocks if b.name == key))
        return options.get("targets", "focal") if key == "argoverse1" else "focal", options.get(
            "min_target_displacement")

    def rule(self, key: str) -> str:
        parts = target_parts(*self.targets(key))
        return f" ({'; '.join(parts)}; evaluated on the usual targets)" if parts else ""

    def size(self, key: str) -> str:
        targets, moving = self.targets(key)
        d = self.plan(key)
        text = d["size_all"] if key == "argoverse1" and targets == "all" else d["size"]
        return text + ("" if moving is None else f"; training keeps only targets that move >= {moving:g} m over the "
                                                  "future (--min-target-displacement; val/test keep every target)")

    def estimate(self, key: str, uses_map: bool) -> float | None:
        budget = self.runner.recipe(next(b for b in self.runner.experiment.blocks if b.name == key))[1]
        per = self.plan(key).get("epoch_seconds", {}).get("map" if uses_map else "map-free")
        if per is None or budget.max_steps_per_epoch or budget.limit or budget.batch_size != 16:
            return None
        if key == "argoverse1" and self.targets(key)[0] == "all":
            counts = _datasets()["av1_train_targets"]
            per *= counts["all"] / counts["focal"]
        return budget.epochs * per

    def block_data(self, block) -> BlockData:
        if block.name == "nuscenes":
            data = super().block_data(block)
            return BlockData(data.missing, data.description, False)
        return BlockData(self.missing(block.name), f"{block.name}: {self.plan(block.name)['title']}"
                         + self.rule(block.name), True)

    def missing(self, key: str, maps: bool = False) -> str | None:
        if key == "nuscenes":
            return super().block_data(next(b for b in self.runner.experiment.blocks if b.name == key)).missing
        return super().missing(key, maps)

    def arm_missing(self, block, arm) -> str | None:
        return self.missing(block.name, maps=True) if "map" in arm.tags and block.name != "nuscenes" else None

    def block_card(self, block) -> dict[str, Any]:
        d = self.plan(block.name)
        card = {"budget": self.runner.recipe(block)[1].describe(), "dataset_size": self.size(block.name),
                "estimated_run_s": {"map-free": self.estimate(block.name, False),
                                    "map": self.estimate(block.name, True)}}
        if not d.get("paper_data"):
            card["small_data"] = _datasets()["small_data"]
        if d.get("map_label", "HD") != "HD":
            card["map_kind"] = "road map: OpenStreetMap road centre lines (map='osm_navmap'), NOT lanes, NOT an HD map"
        return card

    def finish_rows(self, rows: list[Row]) -> list[Row]:
        for row in rows:  # every row of a dataset, the improvement rows too, is on that dataset
            row.standin = not self.plan(row.block).get("paper_data")
        return rows

    def one_budget(self) -> bool:
        return False

    def paper_title(self) -> str:
        return f"{self.runner.paper.dataset} test set, full data"

    def protocol_of(self, key: str) -> str:
        d = self.plan(key)
        return _datasets()["protocol_av1"] + d["road_map"] if key == "argoverse1" else d["protocol"]

    def groups(self, rows: list[Row]) -> list[dict[str, Any]]:
        out = []
        for block in self.runner.selected_blocks():
            key, d = block.name, self.plan(block.name)
            budget, data = self.runner.recipe(block)[1], self.block_data(block)
            m, paper_data, split = d.get("map_label", "HD"), bool(d.get("paper_data")), block.split or "test"
            free, mapped = self.estimate(key, False), self.estimate(key, True)
            est = ("estimated wall time per run on this 2-core CPU (1 thread, from a timed 1-epoch run): map-free "
                   f"{'?' if free is None else f'{free / 60:.0f} min'}, with the {m} "
                   f"{'?' if mapped is None else f'{mapped / 60:.0f} min'}")
            lines = [f"data: {self.size(key)}" + ("" if paper_data else f" — {_datasets()['small_data']}"),
                     f"protocol: {self.protocol_of(key)}; evaluated on the {split} split",
                     f"budget: {budget.describe()}; {est}"] + ([data.missing] if data.missing else [])
            title = (f"{key}: {d['title']}" if not paper_data else d["title"]) + self.rule(key)
            out.append({"key": key, "title": title, "labels": [r.label for r in rows if r.block == key],
                        "paper_data": paper_data, "lines": lines,
                        "info": {"size": self.size(key), "budget": budget.to_dict(), "eval_split": split, "map": m,
                                 "small_data": None if paper_data else _datasets()["small_data"],
                                 "targets": self.targets(key)[0] if key == "argoverse1" else None}})
        return out

    def setup(self) -> dict[str, Any]:
        params = self.runner.params
        out = {"ours": self.texts["ours"], "dataset": "; ".join(g["title"] for g in self.groups([])),
               "protocol": f"per dataset (below). Modes: {self.k_rule(one=False)}; best-of-K per agent. "
                           f"Paper: {self.runner.paper.protocol}.",
               "budget": "; ".join(f"{b.name}: {self.runner.recipe(b)[1].describe()}"
                                   for b in self.runner.selected_blocks())}
        if params.tag_seeds.get("map") and "map" not in params.skip_tags:
            out["seeds"] = (", ".join(str(s) for s in params.seeds) + " (map-free rows); map rows: "
                            + ", ".join(str(s) for s in params.tag_seeds["map"]) + " (--map-seeds); every effect and "
                            "share pairs the seeds its two rows share")
        return out

    def notes(self) -> list[str]:
        small = _datasets()["small_data"]
        return super().notes() + [f"{small[0].upper()}{small[1:]}."]

    def paper_share(self) -> dict[str, float | None]:
        rows = self.runner.paper.rows
        out = {}
        for metric in self.runner.experiment.metrics:
            b, p, m = rows["LAformer"][metric], rows["LAformer+PnS"][metric], rows["LAformer+HD"][metric]
            out[metric] = 100.0 * (b - p) / (b - m) if b - m > 0 else None
        return out

    def shares(self, rows: list[Row]) -> list[dict[str, Any]]:
        from pns_plugin.experiments.runner import common_seeds

        by = {(r.block, r.label): r for r in rows}
        out = []
        for block in self.runner.selected_blocks():
            p, m = block.vars["prefix"], block.vars["map"]
            for form in ("paper", "extended"):
                if form not in (self.runner.params.forms or ("paper", "extended")):
                    continue
                suffix = "" if form == "paper" else " [extended]"
                three = (by[(block.name, p + "LAformer")], by[(block.name, p + "LAformer+PnS" + suffix)],
                         by[(block.name, p + f"LAformer+{m}")])
                for metric in self.runner.experiment.metrics:
                    entry: dict[str, Any] = {"dataset": block.name, "map": m, "pns_form": form, "metric": metric,
                                             "baseline": three[0].label, "pns_row": three[1].label,
                                             "map_row": three[2].label}
                    ms = [r.measurement for r in three]
                    if any(not r.measured or x is None for r, x in zip(three, ms)):
                        entry["status"] = "not run: needs the three rows measured"
                        out.append(entry)
                        continue
                    paired = common_seeds(*ms)
                    if paired[0] is not ms[0]:
                        entry["paired_on_seeds"] = list(paired[0].seeds)
                    if not paired[0].seeds:
                        entry["status"] = "not comparable: the rows share no seed"
                    elif any(metric not in x.per_seed for x in paired):
                        entry["status"] = "not comparable: the rows lack the metric"
                    else:
                        entry.update(seeds=paired[0].seeds, **recovered_share(*(x.per_seed[metric] for x in paired)))
                        entry["status"] = ("measured" if entry["n"] else "no share: the map lowers the error for no "
                                           "seed (its gain is not positive)")
                    out.append(entry)
        return out

    def extra_json(self, report) -> dict[str, Any]:
        return {"map_gain_recovered": self.shares(report.rows), "paper_share_percent": self.paper_share()}

    def sections(self, report) -> list[tuple[str, str]]:
        paper, cols = self.paper_share(), self.runner.paper.columns
        lines = ["Share = 100 · (LAformer − LAformer+PnS) / (LAformer − LAformer+map) per seed, for the seeds where "
                 "the map lowers the error (map's gain > 0); mean and paired-t 95 % CI over those seeds (CI from 3 of "
                 "them); 'share of means' is the same ratio of the seed means. 100 % = PnS recovers the whole gain "
                 "of the map; 0 % = none of it; below 0 = PnS is worse than LAformer without it.", "",
                 "The paper's share (its Table 2: nuScenes, full data, HD map): " + ", ".join(
                     f"{cols[m]} {v:.1f} %" for m, v in paper.items() if v is not None)
                 + " — the paper's number, not a reference for the small sets below.", "",
                 "| dataset | map | PnS form | metric | map's gain per seed (m) | PnS gain per seed (m) | share per "
                 "seed | mean share | 95 % CI | share of means | status |", "|" + "---|" * 11]
        for e in self.shares(report.rows):
            head = f"| {e['dataset']} | {e['map']} | {e['pns_form']} | {e['metric']} | "
            if "share_percent" not in e:
                lines.append(head + f"- | - | - | - | - | - | {e['status']} |")
                continue
            shares = ", ".join("n/a" if s is None else f"{s:.0f} %" for s in e["share_percent"])
            ci = "-" if e["ci95"] is None else f"[{e['ci95'][0]:.0f}, {e['ci95'][1]:.0f}] %"
            mean = "-" if e["mean_percent"] is None else f"{e['mean_percent']:.0f} % (n={e['n']})"
            of = "-" if e["share_of_means_percent"] is None else f"{e['share_of_means_percent']:.0f} %"
            lines.append(head + ", ".join(f"{g:+.3f}" for g in e["map_gain"]) + " | " + ", ".join(
                f"{g:+.3f}" for g in e["pns_gain"]) + f" | {shares} | {mean} | {ci} | {of} | {e['status']} |")
        return [("Share of the map's gain recovered by map-free PnS", "\n".join(lines))]


# ---------------------------------------------------------------------------------------------------- Table 4
class Table4(Vehicle):
    """Table 4: ours on nuScenes trainval (where the devkit tables are), on nuScenes-mini (labelled so, never against
    the paper's numbers) or on the Argoverse 1 stand-in, between the paper's quoted literature rows."""

    TITLES = {"nuscenes": "nuScenes v1.0-trainval (the paper's data; nuscenes-devkit): train -> val",
              "nuscenes_scenarionet": "nuScenes v1.0-mini, 10 scenes (nuscenes_scenarionet)",
              "argoverse1": "Argoverse 1, 2 Hz, 5 + 6 points (NOT nuScenes) (stand-in)"}

    def block_data(self, block) -> BlockData:
        data = super().block_data(block)
        if block.name == "nuscenes_scenarionet":
            return BlockData(data.missing, f"nuscenes_scenarionet: {_datasets()['mini_label']}", True)
        return BlockData(data.missing, data.description, data.standin and block.name == "argoverse1")

    def block_card(self, block) -> dict[str, Any]:
        if block.name != "nuscenes_scenarionet":
            return {}
        d, mini = _datasets()["nuscenes_scenarionet"], _datasets()["mini_label"]
        return {"budget": self.runner.recipe(block)[1].describe(), "dataset_size": d["size"],
                **super().block_card(block), "small_data": _datasets()["small_data"],
                "not_the_papers_data": f"{mini}: NOT the paper's nuScenes trainval / test numbers"}

    def finish_rows(self, rows: list[Row]) -> list[Row]:
        paper = self.runner.paper
        quoted = {name: Row(name, paper, name, Status.QUOTED, note=paper.row_notes[name]) for name in paper.row_notes}
        return [quoted["AgentFormer"], quoted["SG-Net"], *rows, quoted["P2T+LBA+HD"], quoted["LaneGCN+LBA+HD"]]

    def groups(self, rows: list[Row]) -> list[dict[str, Any]]:
        out = []
        for block in self.runner.selected_blocks():
            budget, data = self.runner.recipe(block)[1], self.block_data(block)
            lines, info = [f"budget: {budget.describe()}"], {"budget": budget.to_dict()}
            if block.name == "nuscenes_scenarionet":
                d = _datasets()[block.name]
                lines = [f"data: {d['size']} — {_datasets()['small_data']}", f"protocol: {d['protocol']}"] + lines
                info = {"size": d["size"], **info, "small_data": _datasets()["small_data"]}
                carved = self.carved_split(block)
                if carved:
                    lines.insert(2, carved)
                    info["carved_split"] = carved
            if block.name == "argoverse1":
                lines.append("another dataset with a 3 s instead of a 6 s horizon: shows that the pipeline runs, "
                             "nothing more")
            out.append({"key": block.name, "title": self.TITLES[block.name], "paper_data": block.name == "nuscenes",
                        "labels": [r.label for r in rows if r.block == block.name],
                        "lines": lines + ([data.missing] if data.missing else []), "info": info})
        return out

    def paper_title(self) -> str:
        return f"{self.runner.paper.dataset} test set, full data"

    def setup(self) -> dict[str, Any]:
        return {"ours": self.texts["ours"], "dataset": "; ".join(g["title"] for g in self.groups([])),
                "protocol": f"per dataset (below). Modes: {self.k_rule()}; best-of-K per agent. "
                            f"Paper: {self.runner.paper.protocol}.",
                "budget": "; ".join(f"{b.name}: {self.runner.recipe(b)[1].describe()}"
                                    for b in self.runner.selected_blocks())}


# ---------------------------------------------------------------------------------------------------- Table 9
class Table9(Paper):
    """Table 9: parameters (at the paper's nuScenes setting) and inference time of untrained LAformer+PnS and
    LAformer+HD, interleaved repeat by repeat in one process, after warm-up, under ``torch.inference_mode`` (CUDA
    synchronised on a GPU); the time is the median per seed, on the 74 real samples of the Argoverse 2 scenario."""

    def model(self, arm, obs_len: int, pred_len: int):
        from pns_plugin.core.config import PnSConfig
        from pns_plugin.engine.models import ModelSpec

        use_map, refinement = arm.options.get("use_map", False), arm.options.get("refinement", False)
        kwargs = dict(hidden_dim=64, num_modes=5, obs_len=obs_len, pred_len=pred_len, use_map=use_map,
                      refinement=refinement, **({"lane_top_k": 2} if use_map else {}))
        return ModelSpec("laformer", kwargs, None if use_map else PnSConfig.paper().to_dict())

    def options(self):
        args = self.runner.args
        repeats = args.repeats or (2 if args.smoke else 20)
        warmup = args.warmup if args.warmup is not None else (1 if args.smoke else 3)
        batches = args.batch_sizes or ([12] if args.smoke else [12, 32])
        arms = [a for a in self.runner.experiment.arms if args.refinement_rows or not a.options.get("refinement")]
        return repeats, warmup, batches, arms

    @staticmethod
    def time_models(models: dict, batches: dict, device, warmup: int, repeats: int) -> dict:
        """``{(name, batch size): [ms, ...]}``: interleaved forwards, ``torch.inference_mode``, synchronised."""
        import time

        import torch

        def sync():
            if device.type == "cuda":
                torch.cuda.synchronize(device)

        times: dict = {(n, b): [] for n in models for b in batches}
        with torch.inference_mode():
            for _ in range(warmup):
                for model in models.values():
                    for batch in batches.values():
                        model(batch)
            sync()
            for _ in range(repeats):
                for name, model in models.items():
                    for bs, batch in batches.items():
                        sync()
                        t0 = time.perf_counter()
                        model(batch)
                        sync()
                        times[(name, bs)].append(1000.0 * (time.perf_counter() - t0))
        return times

    def measure(self) -> list[Row]:
        import torch

        from pns_plugin.engine.models import build_model
        from pns_plugin.engine.runtime import resolve_device

        repeats, warmup, batch_sizes, arms = self.options()
        device, paper = resolve_device(self.runner.params.device), self.runner.paper
        seeds = list(self.runner.params.seeds)
        base = self.root / "av2_motion_forecasting_sample" if self.root else None
        found = sorted(p.parent for p in base.glob("*/scenario_*.parquet")) if base and base.is_dir() else []
        self.scenario = found[0] if found else None
        print(f"Table 9: parameters and inference time on {device}, batches {batch_sizes}, {warmup} warm-up + "
              f"{repeats} timed forwards (median)", flush=True)
        count = {n: {a.name: sum(p.numel() for p in build_model(self.model(a, *n)).parameters()) for a in arms}
                 for n in ((5, 12), (20, 30))}
        missing, samples = None, []
        if self.scenario is None:
            missing = ("not run: Argoverse 2 sample (av2_motion_forecasting_sample/<id>/) not available under the "
                       "data root")
        else:
            from pns_plugin.data.vehicle.argoverse2 import multi_target_samples

            samples = multi_target_samples(self.scenario)
            if len(samples) < max(batch_sizes):
                missing = f"not run: only {len(samples)} samples in {self.scenario.name}, batch {max(batch_sizes)} " \
                          "needs more"
        self.samples, self.batch_info, times = samples, {}, {}
        if missing is None:
            from pns_plugin.data.vehicle.dataset import collate_vehicle

            batches = {bs: collate_vehicle(samples[:bs]).to(device) for bs in batch_sizes}
            self.batch_info = {bs: {"samples": bs, "agent_rows": int(b.agent_mask.any(-1).sum()),
                                    "lane_segments": int(b.lane_mask.any(-1).sum()) if b.lane_mask is not None else 0}
                               for bs, b in batches.items()}
            for seed in seeds:
                torch.manual_seed(seed)
                models = {a.name: build_model(self.model(a, 20, 30)).to(device).eval() for a in arms}
                for key, values in self.time_models(models, batches, device, warmup, repeats).items():
                    times.setdefault(key, []).append(values)
        rows = []
        for bs in batch_sizes:
            for a in arms:
                paper_row = f"{a.paper_row}, batch {bs}" if bs in (12, 32) else None
                card = {"params_at_nuscenes_setting": count[(5, 12)][a.name],
                        "params_at_timed_setting": count[(20, 30)][a.name],
                        "timed_setting": "D = 64, 5 modes, 20 + 30 points (AV2 at 10 Hz)",
                        "params_setting": "D = 64, 5 modes, 5 + 12 points (nuScenes, the paper's)"}
                form = "paper" if "PnS" in a.name else None
                params = float(count[(5, 12)][a.name])
                if missing:
                    m = Measurement({"params": params}, {"params": None}, {"params": [params]}, seeds, [], 0.0, [],
                                    "-")
                    rows.append(Row(f"{a.name}, batch {bs}", paper, paper_row, Status.PARTIAL, m, extra_card=card,
                                    pns_form=form, reason=f"params measured; time {missing}"))
                    continue
                runs = times[(a.name, bs)]
                medians = [statistics.median(v) for v in runs]
                flat = sorted(sum(runs, []))
                m = Measurement(
                    {"params": params, "time_ms": statistics.fmean(medians)},
                    {"params": None, "time_ms": statistics.stdev(medians) if len(medians) > 1 else None},
                    {"params": [params] * len(medians), "time_ms": medians}, seeds,
                    [{"dataset": "argoverse2", "split": f"scenario {self.scenario.name} (multi_target_samples)",
                      "num_samples": len(samples), "batch": self.batch_info[bs], "time_ms_min": flat[0],
                      "time_ms_p90": flat[min(len(flat) - 1, int(0.9 * len(flat)))]}],
                    0.0, [], "Argoverse 2 (one scenario, 10 Hz)")
                rows.append(Row(f"{a.name}, batch {bs}", paper, paper_row, Status.MEASURED, m, standin=True,
                                extra_card=card, pns_form=form))
        self.missing_time = missing
        return rows

    def effects(self):
        from pns_plugin.experiments.runner import EffectValue

        _, _, batch_sizes, arms = self.options()
        names = {a.name for a in arms}
        out = []
        for bs in batch_sizes:
            if self.missing_time is None and bs in (12, 32):
                for suffix in ("", " (+refinement)"):
                    if f"LAformer+HD{suffix}" in names:
                        out.append(EffectValue(f"LAformer+HD{suffix} vs LAformer+PnS{suffix}, batch {bs}", "time_ms",
                                               f"LAformer+PnS{suffix}, batch {bs}", f"LAformer+HD{suffix}, batch {bs}"))
        first = batch_sizes[0]
        return out + [EffectValue("LAformer+HD vs LAformer+PnS (parameters)", "params", f"LAformer+PnS, batch {first}",
                                  f"LAformer+HD, batch {first}")]

    def one_budget(self) -> bool:
        return False

    def setup(self) -> dict[str, Any]:
        import torch

        repeats, warmup, _, _ = self.options()
        device = str(self.runner.params.device)
        from pns_plugin.engine.runtime import resolve_device

        cuda = resolve_device(device).type == "cuda"
        return {"ours": self.texts["ours"],
                "dataset": (f"Argoverse 2 scenario {self.scenario.name}: {len(self.samples)} multi-target samples "
                            "with lanes") if self.scenario else "Argoverse 2 sample: absent",
                "protocol": f"batch = that many target-centric samples (each with its neighbours and lanes); {warmup} "
                            f"warm-up + {repeats} timed forwards per model and batch, interleaved; median ms; "
                            f"torch.inference_mode; {'CUDA synchronised' if cuda else 'CPU'}; torch threads "
                            f"{torch.get_num_threads()}",
                "timing_repeats": repeats, "timing_warmup": warmup, "batches": self.batch_info}

    def notes(self) -> list[str]:
        paper = self.runner.paper
        hd, pns = paper.rows["LAformer+HD, batch 12"]["params"], paper.rows["LAformer+PnS, batch 12"]["params"]
        return [n.format(hd=f"{hd / 1000:.0f}K", pns=f"{pns / 1000:.0f}K") for n in self.texts["notes"]]

    def sections(self, report) -> list[tuple[str, str]]:
        by, paper = {r.label: r for r in report.rows}, self.runner.paper.rows
        lines = ["| batch | pair | paper time ratio (HD / PnS) | ours | paper params ratio | ours |",
                 "|---|---|---|---|---|---|"]
        for bs in self.options()[2]:
            for suffix in ("", " (+refinement)"):
                a, b = by.get(f"LAformer+PnS{suffix}, batch {bs}"), by.get(f"LAformer+HD{suffix}, batch {bs}")
                if a is None or b is None or a.measurement is None or b.measurement is None:
                    continue
                pt = pp = "-"
                if bs in (12, 32):
                    pa, pb = paper[f"LAformer+PnS, batch {bs}"], paper[f"LAformer+HD, batch {bs}"]
                    pt, pp = f"{pb['time_ms'] / pa['time_ms']:.2f}", f"{pb['params'] / pa['params']:.2f}"
                ta, tb = a.measurement.mean.get("time_ms"), b.measurement.mean.get("time_ms")
                ot = f"{tb / ta:.2f}" if ta and tb else "not run"
                op = f"{b.measurement.mean['params'] / a.measurement.mean['params']:.2f}"
                lines.append(f"| {bs} | LAformer+HD{suffix} / LAformer+PnS{suffix} | {pt} | {ot} | {pp} | {op} |")
        return [("+HD / +PnS ratio, measured in one run", "\n".join(lines))]
