"""Run records keep their evaluated split's per-target errors (issue 39 item 5): compact columns with sample ids and
the predecessor flag, whose means are the record's metrics up to the stored millimetre, and which never enter the
metrics (a run's numbers are those of a run without them)."""

from __future__ import annotations

import math

import pytest

from pns_plugin.apps.train_flags import FLAGS
from pns_plugin.core.errors import InputError
from pns_plugin.engine.strata import compact_rows, expand_rows
from pns_plugin.experiments.store import Job, RunStore

TINY = ["--backbone", "gatraj", "--dataset", "world", "--world-scenes", "12", "--batch-size", "4", "--hidden-dim", "8",
        "--num-modes", "3", "--epochs", "1", "--max-steps-per-epoch", "2", "--device", "cpu", "--no-progress"]


def test_compact_rows_round_trip_to_the_millimetre():
    rows = [{"sample_id": "s1", "agent_id": 3, "has_predecessor_fraction": 0.75, "has_predecessor": True,
             "minADE_3": 1.23449, "minFDE_3": 2.0006, "MR_3": 1.0},
            {"sample_id": "s2", "agent_id": 0, "has_predecessor_fraction": float("nan"), "has_predecessor": None,
             "minADE_3": 0.0004, "minFDE_3": 10.5, "MR_3": 0.0}]
    back = expand_rows(compact_rows(rows))
    assert [r["sample_id"] for r in back] == ["s1", "s2"] and [r["agent_id"] for r in back] == [3, 0]
    assert back[0]["minADE_3"] == 1.234 and back[0]["minFDE_3"] == 2.001 and back[1]["minADE_3"] == 0.0
    assert back[0]["has_predecessor"] is True and back[1]["has_predecessor"] is None
    assert math.isnan(back[1]["has_predecessor_fraction"]) and back[1]["MR_3"] == 0


def test_expand_rows_names_what_is_wrong():
    with pytest.raises(InputError, match="record x: expected a per-target entry"):
        expand_rows({"data": "abc"}, "record x")
    entry = compact_rows([{"sample_id": "a", "minADE_1": 1.0}])
    with pytest.raises(InputError, match="record y: columns of \\[1\\] rows, expected 2"):
        expand_rows({**entry, "num_targets": 2}, "record y")


@pytest.mark.parametrize("validated", [False, True])
def test_a_run_record_keeps_its_per_target_errors(tmp_path, validated):
    """Both ways a run evaluates (at its last epoch, or once with the validation-selected model): one row per
    evaluated target, whose means are the record's metrics to the millimetre; the eval file the fingerprint digests
    holds the metrics alone."""
    data, spec, cfg = FLAGS.parse(TINY + (["--val-every", "1"] if validated else []))
    record = RunStore(tmp_path / "work", None, code_version="v1", clean=True).run(Job(data, spec, cfg, (3, 1)))
    rows = expand_rows(record["per_target"], "record")
    assert len(rows) == record["eval"]["num_agents"] == record["per_target"]["num_targets"]
    for key in ("minADE_3", "minFDE_3", "minADE_1", "minFDE_1"):
        assert sum(r[key] for r in rows) / len(rows) == pytest.approx(record["eval"][key], abs=5e-4)
    assert {r["has_predecessor"] for r in rows} <= {True, False}  # the world's batches give every target a flag
    assert len({(r["sample_id"], r["agent_id"]) for r in rows}) == len(rows)
    import json

    evaluated = json.loads((tmp_path / "work" / record["run_dir"].rsplit("/", 1)[-1] / "eval_test.json").read_text())
    assert "per_target" not in evaluated["metrics"]


def test_verify_adds_a_bit_identical_reruns_per_target_errors(tmp_path):
    """``pns reproduce verify --keep-per-target``: a record made before records kept per-target errors gets the
    rerun's when the rerun is bit-identical, sealed again; a record that has them is left as it is."""
    import json

    from pns_plugin.experiments.records import read_record, write_record
    from pns_plugin.experiments.verify import verify_record

    data, spec, cfg = FLAGS.parse(TINY + ["--threads", "1"])
    store = tmp_path / "store"  # the store keeps clean-tree runs only: the run folder's record stands in for it
    record = RunStore(tmp_path / "work", store).run(Job(data, spec, cfg, (3, 1)))
    path = tmp_path / "work" / record["run_dir"].rsplit("/", 1)[-1] / "reproduction.json"
    old = {k: v for k, v in read_record(path).items() if k not in ("per_target", "record_sha256")}
    write_record(path, old)
    entry = verify_record(path, "", tmp_path / "rerun", store, keep_per_target=True)
    assert entry["verdict"] == "bit-identical" and entry["per_target_added"] is True
    now = read_record(path)
    assert now["per_target"] == record["per_target"] and {k: now[k] for k in old} == json.loads(json.dumps(old))
    assert "per_target_added" in now
    again = verify_record(path, "", tmp_path / "rerun2", store, keep_per_target=True)
    assert again["verdict"] == "bit-identical" and "per_target_added" not in again


@pytest.mark.parametrize("kwargs, box", [({"neighbor_threshold": 4.0}, 4.0), ({}, 10.0)])
def test_every_recorder_takes_the_models_neighbour_box(kwargs, box):
    """Training's recorder (engine/run.py), ``pns eval --per-target`` and the trivial tracers read the candidates'
    box from one place: a GATraj built with a 4 m box is stratified over the same 4 m candidates everywhere."""
    import argparse

    from pns_plugin.apps.cli import _per_target_recorder
    from pns_plugin.engine.models import ModelSpec
    from pns_plugin.engine.probe import DEFAULT_BOX, neighbor_box
    from pns_plugin.engine.run import _Recorders

    spec = ModelSpec("gatraj", dict(kwargs))
    assert neighbor_box(spec) == box and DEFAULT_BOX == 10.0
    assert _Recorders(spec).fresh().neighbor_threshold == box
    args = argparse.Namespace(per_target="rows.jsonl", strata=None)
    assert _per_target_recorder(args, spec).neighbor_threshold == box
    assert _per_target_recorder(argparse.Namespace(per_target=None, strata=None), spec) is None
