"""Table 2 on the real map datasets (and Table 4's nuScenes-mini rows): labels, forms, the recovered share,
budgets, the run cache and the clean-tree rule."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
from pns_reproductions import table2, table4
from pns_reproductions.hooks import DATASETS, recovered_share
from pns_reproductions.tables import experiment, paper, params_of, parser
from test_reproductions import fake_runs

from pns_plugin.experiments.runner import Runner
from pns_plugin.experiments.store import RunStore

DATA_ROOT = os.environ.get("PNS_DATA_ROOT", "")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py
SMALL = ("av2_sensor", "nuscenes_scenarionet", "argoverse2", "argoverse1")
MINI_LABEL = "nuScenes v1.0-mini, 10 scenes"
FOLDERS = {"av2_sensor": ["av2_sensor_tracks_with_maps"], "nuscenes_scenarionet": ["nuscenes_mini_scenarionet"],
           "argoverse2": ["av2_motion_forecasting_sample"],
           "argoverse1": ["argoverse1_forecasting_subset/data", "argoverse1_navmap_osm"]}


def runner(argv: list[str]) -> Runner:
    """Table 2's runner for a command line (nothing runs)."""
    args = parser(2).parse_args(argv)
    args.smoke = getattr(args, "smoke", False)
    r = Runner(experiment(2), params_of(2, args), RunStore("unused", code_version="v", clean=True), paper(2))
    r.args = args
    return r
MAP_LABEL = {"av2_sensor": "HD", "nuscenes_scenarionet": "HD", "argoverse2": "HD", "argoverse1": "road map"}


def expected_rows(key: str) -> dict[str, str | None]:
    """Row label -> PnS form of one small dataset's group (the improvement rows included)."""
    p, m = f"{key}: ", MAP_LABEL[key]
    out: dict[str, str | None] = {}
    for plain, pns, tag in (("LAformer", "LAformer+PnS", "map-free"), (f"LAformer+{m}", f"LAformer+{m}+PnS",
                                                                       f"with {m}")):
        out[p + plain] = None
        out[p + pns] = "paper"
        out[p + pns + " [extended]"] = "extended"
        out[p + f"Improvement (PnS, {tag})"] = "paper"
        out[p + f"Improvement (PnS, {tag}) [extended]"] = "extended"
    return out


# ------------------------------------------------------------------------------------------- the share, by hand
def test_recovered_share_by_hand():
    # seed 0: map gain 1.0, PnS gain 0.2 -> 20 %; seed 1: 0.5 / 0.0 -> 0 %; seed 2: 0.5 / 0.1 -> 20 %;
    # seed 3: the map is worse (gain -0.2): no share for that seed
    got = recovered_share([2.0, 1.5, 1.8, 1.0], [1.8, 1.5, 1.7, 1.1], [1.0, 1.0, 1.3, 1.2])
    assert got["map_gain"] == pytest.approx([1.0, 0.5, 0.5, -0.2])
    assert got["pns_gain"] == pytest.approx([0.2, 0.0, 0.1, -0.1])
    assert got["share_percent"][:3] == pytest.approx([20.0, 0.0, 20.0]) and got["share_percent"][3] is None
    assert got["n"] == 3 and got["seeds_without_map_gain"] == 1
    assert got["mean_percent"] == pytest.approx(40.0 / 3)
    # paired t over the 3 shares: sd = sqrt(((20-13.33)^2 * 2 + 13.33^2) / 2) = 11.547, t_{0.975, 2} = 4.302653
    half = 4.302653 * math.sqrt(((20 - 40 / 3) ** 2 * 2 + (40 / 3) ** 2) / 2) / math.sqrt(3)
    assert got["ci95"] == pytest.approx([40 / 3 - half, 40 / 3 + half], abs=1e-4)
    # share of the means: mean PnS gain 0.05 over mean map gain 0.45
    assert got["share_of_means_percent"] == pytest.approx(100 * 0.05 / 0.45)


def test_recovered_share_edge_cases():
    two = recovered_share([2.0, 2.0], [1.5, 1.0], [1.0, 1.0])
    assert two["share_percent"] == pytest.approx([50.0, 100.0]) and two["ci95"] is None and two["n"] == 2
    none = recovered_share([1.0, 1.0, 1.0], [0.9, 0.9, 0.9], [1.1, 1.0, 1.2])  # the map never helps
    assert none["n"] == 0 and none["mean_percent"] is None and none["share_of_means_percent"] is None
    with pytest.raises(ValueError):
        recovered_share([1.0], [1.0, 2.0], [1.0])


def test_paper_share_is_the_papers_own_ratio():
    share = runner([]).hooks.paper_share()  # (LAformer - LAformer+PnS) / (LAformer - LAformer+HD), its Table 2
    assert share["minADE_5"] == pytest.approx(100 * (1.57 - 1.49) / (1.57 - 1.19))
    assert share["minADE_10"] == pytest.approx(100 * (1.32 - 1.19) / (1.32 - 0.93))


# ------------------------------------------------------------------------------------------- labels and budgets
def test_road_map_rows_are_never_hd(tmp_path):
    r = runner(["--dataset", "all"])
    labels = [item["label"] for item in r.plan() if item["block"].name == "argoverse1"]
    assert "argoverse1: LAformer+road map" in labels and not any("HD" in label for label in labels)
    effects = [e for e in r.effects() if e.label.startswith("argoverse1:")]
    assert effects and all("HD" not in e.label and "HD" not in e.base and "HD" not in e.other for e in effects)
    av1 = next(b for b in experiment(2).blocks if b.name == "argoverse1")
    assert av1.tag_options == {"map": {"map": "osm_navmap"}}
    items = [i for i in r.plan() if i["block"].name == "av2_sensor" and i["form"] in (None, "paper")
             and i["arm"].improvement is None]
    assert [i["block"].text(i["arm"].paper_row) for i in items] == ["LAformer", "LAformer+PnS", "LAformer+HD",
                                                                    "LAformer+HD+PnS"]
    paper_data = [i["label"] for i in r.plan() if i["block"].name == "nuscenes" and i["form"] in (None, "paper")
                  and i["arm"].improvement is None]  # the paper's data keeps the paper's labels
    assert paper_data == ["LAformer", "LAformer+PnS", "LAformer+HD", "LAformer+HD+PnS"]


def test_every_dataset_has_a_smoke_and_a_default_budget():
    defaults = {"nuscenes": 25, "av2_sensor": 10, "nuscenes_scenarionet": 4, "argoverse2": 50, "argoverse1": 25}
    limits = {"nuscenes": 40, "argoverse1": 40}
    smoke, default = runner(["--smoke"]), runner([])
    for block in experiment(2).blocks:
        s = smoke.recipe(block)[1]
        assert (s.name, s.epochs, s.max_steps_per_epoch, s.batch_size) == ("smoke", 1, 2, 8)
        assert s.limit == limits.get(block.name, 1)
        d = default.recipe(block)[1]
        assert d.name == "default" and d.max_steps_per_epoch is None and d.limit is None
        assert d.epochs == defaults[block.name]
        if block.name in SMALL:  # the documented default fits this CPU: 3 seeds x 6 rows in at most 5 h, one process
            free, mapped = (default.hooks.estimate(block.name, m) for m in (False, True))
            assert free is not None and mapped is not None and 3 * 3 * (free + mapped) <= 5 * 3600
    over = runner(["--epochs", "3", "--batch-size", "32"]).recipe(experiment(2).blocks[1])[1]
    assert (over.name, over.epochs, over.batch_size) == ("default+overrides", 3, 32)


def test_several_datasets_with_their_own_epochs():
    import argparse

    r = runner(["--datasets", "av2_sensor", "argoverse2", "--epochs", "7", "--dataset-epochs", "av2_sensor=3"])
    assert [b.name for b in r.selected_blocks()] == ["av2_sensor", "argoverse2"]
    assert [r.recipe(b)[1].epochs for b in r.selected_blocks()] == [3, 7]
    assert [b.name for b in runner(["--dataset", "argoverse1"]).selected_blocks()] == ["argoverse1"]
    assert [b.name for b in runner([]).selected_blocks()] == [b.name for b in experiment(2).blocks]
    from pns_reproductions.tables import _key_value

    for bad in ("av2_sensor", "nope=3", "av2_sensor=0", "av2_sensor=x"):
        with pytest.raises(argparse.ArgumentTypeError, match="KEY=EPOCHS"):
            _key_value([b.name for b in experiment(2).blocks])(bad)


# ------------------------------------------------------------------------------------------- plumbing (no training)
def _value(job):
    """LAformer 2.0, +PnS 1.9, +map 1.6, +map+PnS 1.55 (+ 0.01 * seed): the map's gain 0.4, PnS's 0.1 -> 25 %."""
    use_map, pns, seed = bool(job.spec.kwargs.get("use_map")), job.spec.pns is not None, job.cfg.seed
    value = (1.6 if use_map else 2.0) - (0.05 if use_map and pns else 0.1 if pns else 0.0) + 0.01 * seed
    return value + 0.02 * seed * pns * (not use_map)  # makes the per-seed shares differ: 25, 20, 15 %


def test_all_rows_go_through_the_run_cache(tmp_path, monkeypatch):
    """``--dataset all``: every row of every small dataset is one run of the run store per seed, on the right data
    (map-free rows without lanes on Argoverse 1, its road-map rows with ``map='osm_navmap'``), and the share has
    its CI from 3 seeds."""
    calls: list[dict] = []
    monkeypatch.setattr(RunStore, "run", fake_runs(calls, tmp_path, _value))
    root = tmp_path / "data"
    for folders in FOLDERS.values():
        for f in folders:
            (root / f).mkdir(parents=True)
    out = tmp_path / "out"
    assert table2.main(["--smoke", "--dataset", "all", "--data-root", str(root), "--seeds", "0", "1", "2",
                        "--out", str(out), "--work-dir", str(tmp_path / "runs")]) == 0
    n_forms = 2
    per_dataset = {key: [c for c in calls if c["dataset"] == key] for key in SMALL}
    for key, got in per_dataset.items():
        assert len(got) == 3 * (2 + 2 * n_forms), key  # (LAformer, +map, PnS rows in each form) x 3 seeds
        assert {c["split"] for c in got} == {"test"}
    assert not [c for c in calls if c["dataset"] == "nuscenes"]  # no v1.0-trainval under this root
    av1 = per_dataset["argoverse1"]
    assert {c["map"] for c in av1 if not c["use_map"]} == {None}
    assert {c["map"] for c in av1 if c["use_map"]} == {"osm_navmap"}
    assert {c["map"] for c in per_dataset["av2_sensor"]} == {"hd"}  # the same data for all of its rows
    assert {c["targets"] for c in per_dataset["argoverse2"]} == {"all"}
    data = json.loads((out / "table2.json").read_text())
    shares = [s for s in data["map_gain_recovered"] if s["status"] == "measured"]
    assert len(shares) == len(SMALL) * n_forms * 2
    paper_form = next(s for s in shares if s["dataset"] == "av2_sensor" and s["pns_form"] == "paper"
                      and s["metric"] == "minADE_5")
    assert paper_form["share_percent"] == pytest.approx([25.0, 20.0, 15.0])
    assert paper_form["mean_percent"] == pytest.approx(20.0) and paper_form["ci95"] is not None
    assert paper_form["ci95"][0] < 20.0 < paper_form["ci95"][1]
    labels = {r["row"] for r in data["rows"]}
    assert not any(label.startswith("argoverse1:") and "HD" in label for label in labels)
    # the road map's effects are read against stated hypotheses; the map-free PnS effect against the paper
    eff = {(e["comparison"], e["metric"], e["pns_form"]): e for e in data["effect_entries"]}
    assert eff[("argoverse1: LAformer+road map vs LAformer", "minADE_5", None)]["paper_relative_change"] is None
    assert eff[("av2_sensor: LAformer+PnS vs LAformer", "minADE_5", "paper")][
        "paper_relative_change"] == pytest.approx(100 * (1.49 - 1.57) / 1.57)


def _argoverse1_folders(tmp_path: Path) -> Path:
    """A data root with Argoverse 1's folders and its road-map folders (empty: the runs are faked)."""
    root = tmp_path / "data"
    for f in FOLDERS["argoverse1"]:
        (root / f).mkdir(parents=True)
    return root


def test_map_seeds_run_the_map_rows_on_their_own_seeds(tmp_path, monkeypatch):
    """``--map-seeds 0 1 2`` with ``--seeds 0 1 2 3 4``: the map rows train 3 seeds, the map-free rows 5; the
    map's effect and the recovered share pair the seeds 0-2 that both rows have."""
    calls: list[dict] = []
    monkeypatch.setattr(RunStore, "run", fake_runs(calls, tmp_path, _value))
    root = _argoverse1_folders(tmp_path)
    out = tmp_path / "out"
    assert table2.main(["--smoke", "--dataset", "argoverse1", "--data-root", str(root), "--seeds", "0", "1", "2",
                        "3", "4", "--map-seeds", "0", "1", "2", "--map-forms", "paper", "--out", str(out),
                        "--work-dir", str(tmp_path / "runs")]) == 0
    assert sorted({c["seed"] for c in calls if c["use_map"]}) == [0, 1, 2]
    assert len([c for c in calls if c["use_map"]]) == 3 * 2  # +map, +map+PnS paper only
    assert len([c for c in calls if not c["use_map"]]) == 5 * 3
    assert sorted({c["seed"] for c in calls if not c["use_map"]}) == [0, 1, 2, 3, 4]
    data = json.loads((out / "table2.json").read_text())
    eff = {(e["comparison"], e["metric"], e["pns_form"]): e for e in data["effect_entries"]}
    assert eff[("argoverse1: LAformer+road map vs LAformer", "minADE_5", None)]["seeds"] == [0, 1, 2]
    assert eff[("argoverse1: LAformer+PnS vs LAformer", "minADE_5", "paper")]["seeds"] == [0, 1, 2, 3, 4]
    share = next(s for s in data["map_gain_recovered"] if s["metric"] == "minADE_5")
    assert share["status"] == "measured" and share["seeds"] == [0, 1, 2] and share["paired_on_seeds"] == [0, 1, 2]
    assert share["share_percent"] == pytest.approx([25.0, 20.0, 15.0])
    assert "map rows: 0, 1, 2 (--map-seeds)" in data["setup"]["seeds"]
    rows = {r["row"]: r for r in data["rows"]}
    assert rows["argoverse1: LAformer+road map+PnS [extended]"]["status"] == (
        "not run: the extended form was not selected (--map-forms paper)")
    assert rows["argoverse1: LAformer+PnS [extended]"]["status"] == "measured"


def test_reuse_only_trains_nothing_and_names_the_seeds_left_out(tmp_path, monkeypatch):
    """``--reuse-only``: every row is read from finished runs; the map+PnS row without a seed-2 run rests on seeds
    0-1 (its card names seed 2), a row without any run reads 'not run', and run_once is never called."""
    records: list[dict] = []
    fake = fake_runs(records, tmp_path, _value)

    def finished(self, job):
        use_map, pns = bool(job.spec.kwargs.get("use_map")), job.spec.pns is not None
        form = job.spec.pns and __import__("pns_plugin").PnSConfig.from_dict(job.spec.pns).form
        if use_map and pns and (job.cfg.seed == 2 or form == "extended"):
            return None  # the map+PnS rows: paper form on seeds 0-1 only, extended form never
        return {**fake(self, job), "reused": True}

    def no_training(*a, **k):
        raise AssertionError("--reuse-only trained a run")

    monkeypatch.setattr(RunStore, "finished", finished)
    monkeypatch.setattr(RunStore, "run", no_training)
    root = _argoverse1_folders(tmp_path)
    out = tmp_path / "out"
    assert table2.main(["--smoke", "--dataset", "argoverse1", "--data-root", str(root), "--seeds", "0", "1", "2",
                        "--reuse-only", "--out", str(out), "--work-dir", str(tmp_path / "runs")]) == 0
    rows = {r["row"]: r for r in json.loads((out / "table2.json").read_text())["rows"]}
    partial = rows["argoverse1: LAformer+road map+PnS"]
    assert partial["status"] == "measured" and partial["protocol_card"]["seeds"] == [0, 1]
    assert partial["protocol_card"]["seeds_not_run"] == [2]
    assert rows["argoverse1: LAformer+road map"]["protocol_card"]["seeds"] == [0, 1, 2]
    assert rows["argoverse1: LAformer+road map+PnS [extended]"]["status"].startswith("not run: no seed of [0, 1, 2]")


def test_results_refuse_a_dirty_tree(tmp_path, monkeypatch):
    """Without ``--smoke``, a dirty tree is refused before anything trains unless ``--allow-dirty`` (then stamped)."""
    from pns_reproductions import tables
    from pns_reproductions.tables import DirtyTreeError

    from pns_plugin.experiments.provenance import TreeState

    monkeypatch.setattr(tables, "tree_state", lambda: TreeState("a" * 40, True, ("x.py",)))
    calls: list[dict] = []
    monkeypatch.setattr(RunStore, "run", fake_runs(calls, tmp_path, _value))
    root = tmp_path / "data"
    (root / FOLDERS["argoverse2"][0]).mkdir(parents=True)
    # --jobs 0: the fake runs are patched into this process (a spawned worker would train for real)
    argv = ["--dataset", "argoverse2", "--data-root", str(root), "--out", str(tmp_path / "out"), "--work-dir",
            str(tmp_path / "runs"), "--jobs", "0"]
    with pytest.raises(DirtyTreeError):
        table2.main(argv)
    assert calls == [] and not (tmp_path / "out").exists()
    assert table2.main(argv + ["--allow-dirty"]) == 0
    stamp = json.loads((tmp_path / "out" / "table2.json").read_text())["provenance"]
    assert stamp["tree_clean"] is False and stamp["allow_dirty"] is True


# ------------------------------------------------------------------------------------------- real smoke runs
@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """Each small dataset's ``--smoke`` path run on its own, then ``--dataset all`` and Table 4 (both reuse the runs
    made in this process). Their wall times are measured in ``benchmarks/pipeline_timings`` (``table2_smoke_*``)."""
    tmp = tmp_path_factory.mktemp("table2_maps")
    work = str(tmp / "runs")
    for key in SMALL:
        assert table2.main(["--smoke", "--dataset", key, "--out", str(tmp / key), "--work-dir", work]) == 0
    assert table2.main(["--smoke", "--dataset", "all", "--out", str(tmp / "all"), "--work-dir", work]) == 0
    assert table4.main(["--smoke", "--out", str(tmp / "all"), "--work-dir", work]) == 0
    return {"dir": tmp, "t2": json.loads((tmp / "all" / "table2.json").read_text()),
            "t4": json.loads((tmp / "all" / "table4.json").read_text()),
            "md": (tmp / "all" / "table2.md").read_text()}


@needs_data
@pytest.mark.parametrize("key", SMALL)
def test_smoke_measures_every_row_with_its_label_and_form(smoke, key):
    rows = {r["row"]: r for r in smoke["t2"]["rows"] if r["dataset"] == key}
    want = expected_rows(key)
    assert set(rows) == set(want)
    for label, form in want.items():
        row = rows[label]
        assert row["status"] == "measured", (label, row["status"])
        assert row["pns_form"] == form and row["standin"] is True
        # never compared with the paper's numbers: no paper value, no difference
        assert all(c["paper"] is None and c["diff"] is None and c["standin"] is not None
                   for c in row["metrics"].values())
        if "Improvement" in label:
            continue
        card = row["protocol_card"]
        assert card["budget"].startswith("smoke: 1 epoch(s), at most 2 steps/epoch")
        assert "SMALL set" in card["small_data"] and card["dataset_size"]
        run = card["runs"][0]
        assert run["pns_train_equivalent"] is True and run["pns_train_command"].startswith("pns train ")
        command = run["pns_train_command"]
        assert f"--dataset {key}" in command and "--max-steps-per-epoch 2" in command
        uses_map = "+HD" in label or "+road map" in label
        assert ("--use-map" in command) == uses_map
        if key == "argoverse1":
            assert ("--map osm_navmap" in command) == uses_map
        else:
            assert "--map hd" in command
    # the map-free and the map rows evaluate on the same samples
    sizes = {rows[label]["protocol_card"]["runs"][0]["num_samples"] for label in want if "Improvement" not in label
             and rows[label]["status"] == "measured"}
    assert len(sizes) == 1
    group = next(g for g in smoke["t2"]["datasets"] if g["key"] == key)
    assert "SMALL set" in group["small_data"] and group["size"]
    shares = [s for s in smoke["t2"]["map_gain_recovered"] if s["dataset"] == key]
    assert {s["status"] for s in shares} <= {"measured", "no share: the map lowers the error for no seed (its gain "
                                                         "is not positive)"}


@needs_data
def test_smoke_report_separates_the_papers_numbers(smoke):
    t2, md = smoke["t2"], smoke["md"]
    assert set(t2["paper_numbers"]["rows"]) == {"LAformer", "LAformer+PnS", "LAformer+HD", "LAformer+HD+PnS"}
    trainval = [r for r in t2["rows"] if r["dataset"] == "nuscenes"]
    assert trainval and all(r["status"].startswith(("not run: nuScenes", "not run: needs both")) for r in trainval)
    assert "argoverse1: LAformer+HD" not in md and "argoverse1: LAformer+road map" in md
    assert "Share of the map's gain recovered by map-free PnS" in md
    assert "the paper's numbers do not apply to this data" in md


@needs_data
def test_table4_mini_rows_are_measured_and_labelled(smoke):
    rows = {r["row"]: r for r in smoke["t4"]["rows"]}
    mini = {k: r for k, r in rows.items() if k.endswith(f"[{MINI_LABEL}]")}
    assert len(mini) == 4
    for row in mini.values():
        assert row["status"] == "measured" and row["standin"] is True and row["dataset"] == "nuscenes_scenarionet"
        assert all(c["paper"] is None and c["diff"] is None for c in row["metrics"].values())
        assert "--dataset nuscenes_scenarionet" in row["protocol_card"]["runs"][0]["pns_train_command"]
    # the trainval rows keep the paper's labels and say why they did not run
    assert rows["LAformer+PnS"]["status"].startswith("not run: nuScenes")
    assert rows["AgentFormer"]["status"] == "quoted"


def test_moving_target_option_reaches_every_row_and_leaves_the_default_unchanged(tmp_path, monkeypatch):
    """``--targets all --min-target-displacement 2`` (the moving-target training of the competence issue): every
    Argoverse 1 row trains on DataSpecs that keep only targets moving >= 2 m, and the card says so; without the
    flag the DataSpecs are those of before (``min_target_displacement=None``), so committed run keys still match."""
    root = _argoverse1_folders(tmp_path)
    for flags, want in ((["--targets", "all", "--min-target-displacement", "2"], 2.0), ([], None)):
        specs: list = []

        def fake(self, job, specs=specs):
            specs.append(job.data)
            return fake_runs([], tmp_path, _value)(self, job)

        monkeypatch.setattr(RunStore, "run", fake)
        out = tmp_path / f"out{len(flags)}"
        assert table2.main(["--smoke", "--dataset", "argoverse1", "--data-root", str(root), "--seeds", "0", "1", "2",
                            "--map-forms", "paper", *flags, "--out", str(out),
                            "--work-dir", str(tmp_path / "runs")]) == 0
        assert specs and {d.min_target_displacement for d in specs} == {want}
        assert {d.targets for d in specs} == {"all" if flags else "focal"}
        data = json.loads((out / "table2.json").read_text())
        size = data["datasets"][0]["size"]
        assert ("move >= 2 m over the future" in size) == bool(flags), size
        # the effects' split names the rule, so they never share a key with the default table's effects
        assert data["effect_entries"]
        splits = {e["split"] for e in data["effect_entries"]} | {e["split"] for e in data["effects"] if e["split"]}
        default = "argoverse1: " + DATASETS()["argoverse1"]["title"]
        want_split = (default + " (every fully observed vehicle a training target; training targets moving "
                      ">= 2 m over the future; evaluated on the usual targets)") if flags else default
        assert splits == {want_split}, splits


def test_moving_target_option_rejects_a_distance_that_is_not_one():
    for bad in ("-1", "two", "nan"):
        with pytest.raises(SystemExit):
            parser(2).parse_args(["--min-target-displacement", bad])
    assert parser(2).parse_args(["--min-target-displacement", "2"]).min_target_displacement == 2.0
