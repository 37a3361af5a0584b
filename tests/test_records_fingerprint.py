"""Sealed run records, the numerics fingerprint and the carry-over of records between code versions."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from pns_reproductions.runner import seal_command as seal_main
from pns_reproductions.tables import effects_config

from pns_plugin.experiments import fingerprint
from pns_plugin.experiments.provenance import REPO_ROOT
from pns_plugin.experiments.records import SEAL, RecordError, check_seal, read_record, record_sha256, seal, write_record
from pns_plugin.experiments.report import collect_effects

RESULTS = REPO_ROOT / "reproductions" / "results"


# ------------------------------------------------------------------------------------------------ seals
def test_a_seal_is_the_sha256_of_the_sorted_compact_json_without_the_seal():
    import hashlib

    record = {"b": [1, 2.5], "a": {"y": None, "x": "t"}}
    expected = hashlib.sha256(b'{"a":{"x":"t","y":null},"b":[1,2.5]}').hexdigest()  # written out by hand
    assert record_sha256(record) == expected
    assert seal(record)[SEAL] == expected and record_sha256(seal(record)) == expected


def test_an_edited_or_unsealed_record_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "laformer-pns-1234.json"
    write_record(path, {"eval": {"minADE_10": 1.25}, "key_src": "{}"})
    assert read_record(path)["eval"]["minADE_10"] == 1.25
    edited = json.loads(path.read_text())
    edited["eval"]["minADE_10"] = 1.25 * 1.07
    path.write_text(json.dumps(edited))
    with pytest.raises(RecordError, match=r"laformer-pns-1234\.json: run record does not match its record_sha256"):
        read_record(path)
    del edited[SEAL]
    path.write_text(json.dumps(edited))
    with pytest.raises(RecordError, match="has no record_sha256"):
        read_record(path)
    path.write_text("[1, 2]")
    with pytest.raises(RecordError, match="JSON list, expected an object"):
        read_record(path)


def test_seal_command_seals_only_unsealed_records_and_check_reports_them(tmp_path, capsys):
    write_record(tmp_path / "sealed.json", {"x": 1})
    (tmp_path / "old.json").write_text(json.dumps({"x": 2}))
    assert seal_main(["--store", str(tmp_path), "--check"]) == 1
    assert "unsealed: " in capsys.readouterr().out
    assert seal_main(["--store", str(tmp_path)]) == 0
    assert "1 record(s) match their seal, 1 sealed now" in capsys.readouterr().out
    assert seal_main(["--store", str(tmp_path), "--check"]) == 0
    tampered = json.loads((tmp_path / "old.json").read_text())
    tampered["x"] = 3
    (tmp_path / "old.json").write_text(json.dumps(tampered))
    with pytest.raises(RecordError, match="old.json: run record does not match"):
        seal_main(["--store", str(tmp_path)])  # never resealed


def test_every_committed_record_matches_its_seal():
    paths = sorted((RESULTS / "runs").glob("*.json"))
    assert len(paths) >= 160
    for path in paths:
        check_seal(json.loads(path.read_text()), path)


def _results_copy(tmp_path: Path, table: str = "table8.json") -> tuple[Path, dict]:
    """A results folder holding one committed table and the records it cites."""
    out = tmp_path / "results"
    (out / "runs").mkdir(parents=True)
    data = json.loads((RESULTS / table).read_text())
    shutil.copy(RESULTS / table, out / table)
    for row in data["rows"]:
        for run in (row.get("protocol_card") or {}).get("runs") or []:
            shutil.copy(RESULTS / "runs" / f"{run['run_id']}.json", out / "runs")
    return out, data


def test_effects_refuse_a_tampered_record_and_a_table_that_disagrees_with_its_records(tmp_path):
    out, data = _results_copy(tmp_path)
    effects = collect_effects(out, config=effects_config())
    assert {e["table"] for e in effects["effects"]} == {8} and len(effects["effects"]) == 8
    run_id = data["rows"][1]["protocol_card"]["runs"][0]["run_id"]
    path = out / "runs" / f"{run_id}.json"
    record = json.loads(path.read_text())
    record["eval"]["minADE_10"] *= 1.07  # the tampering: numbers edited, seal left
    path.write_text(json.dumps(record))
    with pytest.raises(RecordError, match=f"{run_id}.json: run record does not match its record_sha256"):
        collect_effects(out, config=effects_config())
    write_record(path, record)  # ... and the seal recomputed: the table no longer matches its records
    with pytest.raises(RecordError, match=r"table8\.json: row 'lambda=0\.1 \[extended\]', minADE_10 of seed 0"):
        collect_effects(out, config=effects_config())
    path.unlink()  # a record gone: the file cannot be checked, so it is not evidence
    effects = collect_effects(out, config=effects_config())
    assert effects["effects"] == [] and effects["excluded"][0]["file"] == "table8.json"
    assert f"no record in the run store (first: {run_id})" in effects["excluded"][0]["why"]
    other = tmp_path / "elsewhere"  # the records in another store: --run-store
    shutil.copytree(RESULTS / "runs", other)
    assert len(collect_effects(out, config=effects_config(store=other))["effects"]) == 8


def test_the_committed_evidence_is_all_checked_against_its_records():
    effects = json.loads((RESULTS / "effects.json").read_text())
    assert not [x for x in effects.get("excluded", []) if "no record" in x["why"]]


# ------------------------------------------------------------------------------------------------ ledger
def _comparison(base: str, head: str, families: dict[str, bool]) -> dict:
    return {"base": {"commit": base * 5, "code_version": base}, "head": {"commit": head * 5, "code_version": head},
            "machine": "m", "families": {f: {"same": same, "head": f"{head}-{f}"} for f, same in families.items()}}


def test_the_numerics_version_follows_comparisons_in_which_the_family_stayed_the_same():
    ledger = {"comparisons": [_comparison("v1", "v2", {"f": True, "g": True}),
                              _comparison("v2", "v3", {"f": True, "g": False}),
                              _comparison("v3", "v4", {"f": True, "g": True})]}
    assert fingerprint.numerics_version("f", "v4", ledger) == "v1"
    assert fingerprint.numerics_version("g", "v4", ledger) == "v3"  # changed between v2 and v3
    assert fingerprint.numerics_version("h", "v4", ledger) == "v4"  # a family no comparison has
    assert fingerprint.numerics_version("f", "v9", ledger) == "v9"  # a code version no comparison has
    chain = fingerprint.carry_over("f", "v4", ledger)
    assert [c["head"] for c in chain] == ["v4" * 5, "v3" * 5, "v2" * 5] and chain[0]["fingerprint"] == "v4-f"
    loop = {"comparisons": [_comparison("a", "b", {"f": True}), _comparison("b", "a", {"f": True})]}
    assert fingerprint.numerics_version("f", "b", loop) in ("a", "b")  # terminates


def test_a_ledger_file_gives_the_run_store_its_numerics_and_travels_to_a_pool(tmp_path):
    import pickle

    path = tmp_path / "fingerprints.json"
    assert fingerprint.Ledger.read(path).numerics("f", "v4") == "v4"  # no ledger yet: nothing carries over
    path.write_text(json.dumps({"comparisons": [_comparison("v1", "v2", {"f": True})]}))
    book = pickle.loads(pickle.dumps(fingerprint.Ledger.read(path)))
    assert book.numerics("f", "v2") == "v1" and book.numerics("g", "v2") == "v2"
    assert [c["base"] for c in book.carry_over("f", "v2")] == ["v1" * 5]
    from pns_reproductions.fingerprint import LEDGER, ledger

    assert LEDGER.parent == RESULTS and ledger().path == LEDGER


# ------------------------------------------------------------------------------------------------ verify
def test_verify_compares_every_number_but_the_times_and_names_the_largest_difference():
    from pns_plugin.experiments.verify import compare_numbers

    record = {"eval": {"minADE_10": 1.0, "minFDE_10": 2.0}, "history": [{"loss": 3.0, "epoch_time_s": 9.0}]}
    assert compare_numbers(record, json.loads(json.dumps(record)))["identical"]
    rerun = {"eval": {"minADE_10": 1.0, "minFDE_10": 2.2}, "history": [{"loss": 3.0, "epoch_time_s": 1.0}]}
    diff = compare_numbers(record, rerun)
    assert not diff["identical"] and diff["compared"] == 3 and diff["largest"]["field"] == "eval.minFDE_10"
    assert compare_numbers(record, {"eval": {"minADE_10": 1.0}, "history": [{"loss": 3.0}]})["missing"] == [
        "eval.minFDE_10"]


def test_verify_names_the_largest_evaluated_difference_and_the_selected_epochs_apart_from_the_history():
    """On another machine class the largest difference is a mid-training validation number: the report also names
    the largest among the evaluated metrics and whether validation selected the same epoch."""
    from pns_plugin.experiments.verify import _detail, compare_numbers

    def record(val, test, best):
        return {"eval": {"minADE_10": test, "minFDE_10": 2.0},
                "history": [{"epoch": 1, "val_minADE_10": val, "val_best_epoch": 1},
                            {"epoch": 2, "val_minADE_10": 1.5, "val_best_epoch": best}]}

    diff = compare_numbers(record(4.0, 1.00, 2), record(6.0, 1.01, 1))
    assert diff["largest"]["field"] == "history[0].val_minADE_10"
    assert diff["largest_eval"]["field"] == "eval.minADE_10" and diff["largest_eval"]["rerun"] == 1.01
    assert diff["selected_epoch"] == {"recorded": 2, "rerun": 1}
    line = _detail(diff)
    assert "history[0].val_minADE_10: 4.0 -> 6.0" in line and "eval.minADE_10: 1.0 -> 1.01" in line
    assert "selected epoch 2 -> 1" in line
    same = compare_numbers(record(4.0, 1.0, 2), record(4.0, 1.0, 2))
    assert same["largest_eval"] is None and same["selected_epoch"] == {"recorded": 2, "rerun": 2}
    assert _detail(same) == "8 numbers compared"
    assert compare_numbers({"eval": {}, "history": []}, {"eval": {}, "history": []})["selected_epoch"] == {
        "recorded": None, "rerun": None}


def test_verify_chooses_named_sampled_or_the_cheapest_record_of_each_family(tmp_path):
    from pns_plugin.experiments.verify import choose_records

    store = tmp_path / "runs"
    for name, fam, wall in (("a", 1, 5.0), ("b", 1, 2.0), ("c", 2, 7.0)):
        key = {"data": {"seed": 0, "dataset": f"d{fam}"}, "model": {}, "train": {"seed": 0}, "ks": [1],
               "rule": "r", "split": "test"}
        write_record(store / f"{name}.json", {"key_src": json.dumps(key), "wall_s": wall})
    assert [p.name for p in choose_records(store, ["c"], None, 0, None, False)] == ["c.json"]
    assert [p.name for p in choose_records(store, [], None, 0, None, True)] == ["b.json", "c.json"]
    assert [p.name for p in choose_records(store, [], 5, 0, 6.0, False)] == ["a.json", "b.json"]
    with pytest.raises(RecordError, match="no such run record"):
        choose_records(store, ["zzz"], None, 0, None, False)


# ------------------------------------------------------------------------------------------------ fingerprint
def _copy_tree(dest: Path) -> Path:
    for folder in fingerprint.PACKAGES.values():
        shutil.copytree(REPO_ROOT / folder, dest / folder, ignore=shutil.ignore_patterns("__pycache__", "results",
                                                                                           "checkpoints"))
    return dest


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path}: the test's edit target {old!r} is gone; pick another line"
    path.write_text(text.replace(old, new, 1))


@pytest.mark.slow
def test_fingerprint_sees_numbers_not_text(tmp_path):
    """A comment and a new module change no family; re-associating one float addition in LAformer's decoder
    changes LAformer's family and leaves GATraj's alone."""
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.models import ModelSpec

    keys = {}
    for name, dataset, backbone, kwargs in (
            ("gatraj", "world", "gatraj", {"hidden_dim": 8, "num_modes": 3, "obs_len": 8, "pred_len": 12}),
            ("laformer", "world_targets", "laformer", {"hidden_dim": 8, "num_modes": 3, "obs_len": 8, "pred_len": 12})):
        data = DataSpec(dataset, batch_size=4)
        cfg = TrainConfig.preset(backbone, val_every=1)
        keys[name] = json.loads(json.dumps({
            "data": data.to_dict(), "model": ModelSpec(backbone, kwargs, None).to_dict(), "train": cfg.to_dict(),
            "ks": [3, 1], "rule": "per_agent", "split": "test"}, default=str))
    specs = {name: fingerprint.tiny_run_spec(key, tmp_path / "no-data") for name, key in keys.items()}

    base = _copy_tree(tmp_path / "base")
    text = _copy_tree(tmp_path / "text")
    _edit(text / "backbones/gatraj/model.py", '"""', '"""\n# a comment changes no number\n')
    (text / "pns_plugin/new_module.py").write_text('"""A module nothing imports."""\nVALUE = 1\n')
    numbers = _copy_tree(tmp_path / "numbers")
    _edit(numbers / "backbones/laformer/decoder.py", "F.elu(self.scale_head(hidden)) + 1.0 + 1e-3",
          "F.elu(self.scale_head(hidden)) + (1.0 + 1e-3)")

    from pns_plugin.experiments.provenance import code_version

    assert len({code_version(base), code_version(text), code_version(numbers)}) == 3  # all three are new code
    got = {name: fingerprint.fingerprint_tree(tree, specs, tmp_path / f"work-{name}", jobs=2)
           for name, tree in (("base", base), ("text", text), ("numbers", numbers))}
    digest = {name: {f: d["digest"] for f, d in runs.items()} for name, runs in got.items()}
    assert digest["text"] == digest["base"]
    assert digest["numbers"]["gatraj"] == digest["base"]["gatraj"]
    assert digest["numbers"]["laformer"] != digest["base"]["laformer"]
    assert "history" in {k for k in got["base"]["laformer"]["parts"]
                         if got["base"]["laformer"]["parts"][k] != got["numbers"]["laformer"]["parts"][k]}


def _tiny_world():
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.models import ModelSpec

    data = DataSpec("world", world={"num_scenes": 8}, eval_scenes=4, batch_size=4)
    spec = ModelSpec("gatraj", {"hidden_dim": 8, "num_modes": 3, "obs_len": 8, "pred_len": 12}, None)
    cfg = TrainConfig.preset("gatraj", epochs=1, max_steps_per_epoch=1, threads=1, progress=False, device="cpu")
    return data, spec, cfg


def test_run_training_pins_threads_before_it_builds_the_model_and_the_data(tmp_path, monkeypatch):
    """Building the model and the data is not bit-identical between thread counts (verify found a record that
    reran bit-identical only with one thread from the start), so run_training pins train_cfg.threads first."""
    import torch

    from pns_plugin.data import registry
    from pns_plugin.engine import models
    from pns_plugin.engine.run import run_training

    seen = {}
    build_model, build_loader = models.build_model, registry.build_loader

    def spy_model(spec):
        seen.setdefault("model", torch.get_num_threads())
        return build_model(spec)

    def spy_loader(*args, **kwargs):
        seen.setdefault("data", torch.get_num_threads())
        return build_loader(*args, **kwargs)

    monkeypatch.setattr(models, "build_model", spy_model)
    monkeypatch.setattr(registry, "build_loader", spy_loader)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        data, spec, cfg = _tiny_world()
        run_training(data, spec, cfg, tmp_path / "run", ks=(3, 1))
    finally:
        torch.set_num_threads(before)
    assert seen == {"model": 1, "data": 1}


def test_the_tiny_runs_shim_tolerates_a_link_another_thread_made_first(tmp_path, monkeypatch):
    """The tiny runs of one tree go in threads that share its import shim: a link made by another run between the
    check and the making is taken as it is (``pns reproduce fingerprint --jobs 2`` raised FileExistsError), and a
    link to another tree still fails."""
    tree, other = tmp_path / "tree", tmp_path / "other"
    for folder in fingerprint.PACKAGES.values():
        (tree / folder).mkdir(parents=True)
        (other / folder).mkdir(parents=True)
    dest = fingerprint._shim(tree, tmp_path / "shim")
    assert {p.name: p.resolve() for p in dest.iterdir()} == {
        name: (tree / folder).resolve() for name, folder in fingerprint.PACKAGES.items()}
    monkeypatch.setattr(Path, "exists", lambda self: False)  # every link appears after its check
    assert fingerprint._shim(tree, dest) == dest
    with pytest.raises(FileExistsError):
        fingerprint._shim(other, dest)
