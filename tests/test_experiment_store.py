"""The run store: code-versioned run keys, no reuse of dirty-tree runs, resume, the record store, carry-over of a
family's records between code versions, and the tree / code-version provenance they rest on."""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest

from pns_plugin.apps.train_flags import FLAGS
from pns_plugin.experiments import provenance
from pns_plugin.experiments.records import RecordError, read_record
from pns_plugin.experiments.store import Job, RunStore, eval_command, evaluated_checkpoint, family_id, key_fields

TINY = ["--backbone", "gatraj", "--dataset", "world", "--world-scenes", "12", "--batch-size", "4", "--hidden-dim", "8",
        "--num-modes", "3", "--epochs", "1", "--max-steps-per-epoch", "2", "--device", "cpu", "--no-progress"]


def _job() -> Job:
    data, spec, cfg = FLAGS.parse(TINY)
    return Job(data, spec, cfg, (3, 1))


def _store(tmp_path: Path, work: str = "work", version: str = "v1", clean: bool = True, store=None, **kw) -> RunStore:
    return RunStore(tmp_path / work, store, code_version=version, clean=clean, **kw)


# ------------------------------------------------------------------------------------------- code version
def _tree(root: Path) -> None:
    for rel in ("pns_plugin/core/a.py", "pns_plugin/apps/cli.py", "pns_plugin/experiments/x.py", "backbones/b.py",
                "adapters/c.py", "reproductions/t.py", "pns_plugin/README.md"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(f"# {rel}\n")


def test_code_version_follows_the_training_sources_only(tmp_path):
    _tree(tmp_path)
    v0 = provenance.code_version(tmp_path)
    names = [rel for rel, _ in provenance.training_source_files(tmp_path)]
    assert names == ["pns_plugin/core/a.py", "backbones/b.py", "adapters/c.py"]
    for rel in ("pns_plugin/apps/cli.py", "pns_plugin/experiments/x.py", "reproductions/t.py", "pns_plugin/README.md"):
        (tmp_path / rel).write_text("changed\n")
        assert provenance.code_version(tmp_path) == v0, rel
    (tmp_path / "backbones/b.py").write_text("x = 1\n")
    assert provenance.code_version(tmp_path) != v0
    (tmp_path / "backbones/b.py").write_text("# backbones/b.py\n")
    (tmp_path / "adapters/new.py").write_text("")
    assert provenance.code_version(tmp_path) != v0


def test_the_installed_packages_have_the_checkouts_code_version():
    """Hashed by repository path whatever the install: the imported packages give the checkout's version."""
    assert provenance.code_version(None) == provenance.code_version(provenance.REPO_ROOT)


def test_an_experiments_own_code_joins_the_version(tmp_path, monkeypatch):
    (tmp_path / "mymodel").mkdir()
    (tmp_path / "mymodel" / "__init__.py").write_text("W = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    base = provenance.code_version(tmp_path)
    mine = provenance.code_version(tmp_path, ("mymodel",))
    assert mine != base
    (tmp_path / "mymodel" / "__init__.py").write_text("W = 2\n")
    assert provenance.code_version(tmp_path, ("mymodel",)) != mine


def _git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=root, check=True,
                   capture_output=True)


def test_tree_state_and_dirty_training_sources(tmp_path):
    _tree(tmp_path)
    assert not provenance.training_sources_dirty(tmp_path)  # an installed copy: no git, so clean
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-q", "-m", "x")
    state = provenance.tree_state(tmp_path)
    assert len(state.commit) == 40 and not state.dirty and state.label == state.commit
    assert not provenance.training_sources_dirty(tmp_path)
    (tmp_path / "pns_plugin/apps/cli.py").write_text("edited\n")  # the apps do not train
    assert provenance.tree_state(tmp_path).dirty and not provenance.training_sources_dirty(tmp_path)
    (tmp_path / "backbones/new.py").write_text("")  # untracked training source
    assert provenance.training_sources_dirty(tmp_path)
    (tmp_path / "backbones/new.py").unlink()
    (tmp_path / "pns_plugin/core/a.py").write_text("edited\n")
    assert provenance.training_sources_dirty(tmp_path)
    assert provenance.tree_state(tmp_path / "nowhere").commit == "unknown"


# ------------------------------------------------------------------------------------------- runs
def test_runs_are_reused_only_at_the_same_code_from_a_clean_tree(tmp_path):
    store = _store(tmp_path)
    first = store.run(_job())
    assert not first["reused"] and first["code_version"] == "v1" and first["training_sources_clean"]
    assert first["pns_train"]["pns_train_equivalent"], first["pns_train"]["differences"]
    assert first["run_dir"] == f"{store.command_dir}/{Path(first['run_dir']).name}"  # relative, never absolute
    assert store.run(_job())["reused"]  # same store (process)
    again = _store(tmp_path).run(_job())  # another process, clean tree: from reproduction.json
    assert again["reused"] and again["eval"] == first["eval"]
    other = _store(tmp_path, version="v2").run(_job())  # the training code changed: a new key, a new run
    assert not other["reused"] and other["run_dir"] != first["run_dir"] and other["eval"] == first["eval"]
    assert not _store(tmp_path, reuse=False).run(_job())["reused"]


def test_a_dirty_tree_run_is_never_reused_by_another_process(tmp_path):
    store = _store(tmp_path, clean=False)
    first = store.run(_job())
    assert not first["training_sources_clean"]
    assert store.run(_job())["reused"]  # the process that made it (the same code in memory) shares it
    assert not _store(tmp_path, clean=False).run(_job())["reused"]


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path):
    store = _store(tmp_path)
    first = store.run(_job())
    run_dir = store.work_dir / Path(first["run_dir"]).name
    (run_dir / "reproduction.json").unlink()  # killed after the checkpoint, before the summary
    resumed = _store(tmp_path).run(_job())
    assert resumed["resumed"] and not resumed["reused"] and resumed["eval"] == first["eval"]
    assert json.loads((run_dir / "run_info.json").read_text())["key_src"] == first["key_src"]


def test_the_run_key_ignores_where_the_data_lives(tmp_path):
    store, job = _store(tmp_path), _job()
    key = store.key(job)
    assert store.key(replace(job, data=replace(job.data, data_root="/elsewhere"))) == key
    assert store.key(replace(job, data=replace(job.data, seed=1))) != key
    assert store.key(replace(job, split="val")) != key
    assert json.loads(key)["code_version"] == "v1"


def test_every_committed_record_key_is_rebuilt_from_its_specs_byte_for_byte():
    """The run key of a configuration never changed: each committed record's key_src is exactly the key the store
    writes for its stored specs, K, rule and split (at the record's own numerics version)."""
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.models import ModelSpec

    records = sorted((provenance.REPO_ROOT / "reproductions" / "results" / "runs").glob("*.json"))
    assert len(records) >= 160
    for path in records:
        record = json.loads(path.read_text())
        stored = json.loads(record["key_src"])
        job = Job(DataSpec.from_dict(record["data_spec"]), ModelSpec.from_dict(record["model_spec"]),
                  TrainConfig.from_dict(record["train_config"]), tuple(stored["ks"]), stored["rule"], stored["split"])
        store = RunStore(Path("unused"), code_version=stored["code_version"], clean=True)
        assert store.key(job) == record["key_src"], path.name
        assert record["key_src"] == json.dumps({**key_fields(job.data, job.spec, job.cfg, job.ks, job.rule, job.split),
                                                "code_version": stored["code_version"]}, sort_keys=True)
        assert path.stem == store.run_dir(job).name


def test_a_stored_run_is_reused_on_another_machine_without_its_work_folder(tmp_path):
    """The record store holds every finished clean run; a fresh work folder reuses it instead of training, and only
    at the same key (configuration and numerics version)."""
    records = tmp_path / "results" / "runs"
    first = _store(tmp_path, "work_a", store=records).run(_job())
    assert not first["reused"] and [p.name for p in records.iterdir()] == [Path(first["run_dir"]).name + ".json"]
    again = _store(tmp_path, "work_b", store=records).run(_job())  # no run folder there
    assert again["reused"] and again["reused_from"] and again["eval"] == first["eval"]
    assert not (tmp_path / "work_b").exists() or not any((tmp_path / "work_b").iterdir())
    assert not _store(tmp_path, "work_b", version="v2", store=records).run(_job())["reused"]
    before = sorted(p.name for p in records.iterdir())
    _store(tmp_path, "work_c", version="v3", clean=False, store=records).run(_job())
    assert sorted(p.name for p in records.iterdir()) == before  # a dirty tree's run is not stored


def test_finished_reads_a_stored_run_and_never_trains(tmp_path, monkeypatch):
    records = tmp_path / "results" / "runs"
    first = _store(tmp_path, "work_a", store=records).run(_job())

    def no_training(*a, **k):
        raise AssertionError("finished trained")

    import pns_plugin.engine.run as engine_run

    monkeypatch.setattr(engine_run, "run_training", no_training)
    store = _store(tmp_path, "work_b", store=records)
    got = store.finished(_job())
    assert got is not None and got["reused"] and got["eval"] == first["eval"]
    other = _job()
    assert store.finished(replace(other, cfg=replace(other.cfg, seed=1))) is None
    assert store.finished(_job()) is not None  # the session
    assert _store(tmp_path, "work_c").finished(_job()) is None  # no store, no run folder
    assert store.run_all([_job(), replace(other, cfg=replace(other.cfg, seed=1))], reuse_only=True)[1] is None


def test_a_validation_selected_run_is_re_evaluated_from_best_pt():
    from types import SimpleNamespace

    assert eval_command("runs/x", "test", (20, 1), "per_agent", "best.pt").startswith("pns eval runs/x/best.pt")
    assert evaluated_checkpoint(SimpleNamespace(val_every=1)) == "best.pt"
    assert evaluated_checkpoint(SimpleNamespace(val_every=0)) == "last.pt"


def test_two_processes_make_the_runs_a_pool_shares(tmp_path):
    """``run_all(workers=2)``: two spawned processes train the jobs; this process then reuses their records."""
    jobs = [_job(), replace(_job(), cfg=replace(_job().cfg, seed=1), data=replace(_job().data, seed=1))]
    store = _store(tmp_path, store=tmp_path / "runs")
    records = store.run_all(jobs, workers=2, threads=1, progress=False)
    assert all(r and not r["reused"] for r in records) and len({r["key_src"] for r in records}) == 2
    assert [r["reused"] for r in store.run_all(jobs)] == [True, True]


# ------------------------------------------------------------------------------------------- carry-over
def _key(**changes):
    path = provenance.REPO_ROOT / "reproductions" / "results" / "runs" / "laformer-pns-082823bd997694e2.json"
    key = json.loads(json.loads(path.read_text())["key_src"])
    for dotted, value in changes.items():
        part, name = dotted.split(".")
        key[part] = {**key[part], name: value}
    return key


def test_a_family_ignores_seeds_sizes_and_where_a_run_lives_but_not_what_it_computes():
    base = family_id(_key())
    for change in ({"data.seed": 7, "train.seed": 7}, {"train.epochs": 3}, {"train.max_steps_per_epoch": 2},
                   {"data.limit": 20}, {"train.threads": 2}):
        assert family_id(_key(**change)) == base, change
    assert family_id({**_key(), "code_version": "other"}) == base
    for change in ({"data.rate_hz": 10}, {"data.targets": "all"}, {"train.lr": 0.5}, {"model.pns": None}):
        assert family_id(_key(**change)) != base, change


def test_a_record_carries_over_exactly_when_the_numerics_say_its_family_kept_its_numbers(tmp_path):
    records = tmp_path / "store"
    first = _store(tmp_path, store=records).run(_job())
    family = first["family"]
    assert first["numerics_version"] == "v1" and not first["reused"]
    (stored,) = records.glob("*.json")
    assert read_record(stored)["eval"] == first["eval"]

    def fresh(same: bool):
        def numerics(f, v):
            return "v1" if (f == family and same) else v

        return _store(tmp_path, "elsewhere", version="v2", store=records, numerics=numerics,
                      carry_over=lambda f, v: [{"base": "v1", "head": v}]).finished(_job())

    assert fresh(False) is None  # the family's numbers changed: a new key, nothing to reuse
    moved = fresh(True)
    assert moved["reused"] and moved["eval"] == first["eval"]
    assert moved["carried_over"]["from_code_version"] == "v1" and moved["carried_over"]["to_code_version"] == "v2"
    assert moved["carried_over"]["by"] == [{"base": "v1", "head": "v2"}]
    record = json.loads(stored.read_text())
    record["eval"]["minADE_3"] = 0.0
    stored.write_text(json.dumps(record))
    with pytest.raises(RecordError, match="does not match its record_sha256"):  # never silently retrained
        fresh(True)
