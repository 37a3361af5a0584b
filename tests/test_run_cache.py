"""Results that cannot go stale: code-versioned run keys, no reuse of dirty-tree runs, resume, the clean-tree rule,
and every reproduction row as an exact ``pns train`` command."""

from __future__ import annotations

import argparse
import json
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest
from pns_reproductions import flags, provenance, run_cache
from pns_reproductions.commands import equivalence, specs_from_command, train_command, train_options
from pns_reproductions.forms import FormUnavailable, form_available, form_of, pns_config

TINY = ["--backbone", "gatraj", "--dataset", "world", "--world-scenes", "12", "--batch-size", "4", "--hidden-dim", "8",
        "--num-modes", "3", "--epochs", "1", "--max-steps-per-epoch", "2", "--device", "cpu", "--no-progress"]


# ------------------------------------------------------------------------------------------- code version
def _tree(root: Path) -> None:
    for rel in ("pns_plugin/core/a.py", "pns_plugin/apps/cli.py", "backbones/b.py", "adapters/c.py",
                "reproductions/t.py", "pns_plugin/README.md"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(f"# {rel}\n")


def test_code_version_follows_the_training_sources_only(tmp_path):
    _tree(tmp_path)
    v0 = provenance.code_version(tmp_path)
    names = [p.relative_to(tmp_path).as_posix() for p in provenance.training_source_files(tmp_path)]
    assert names == ["pns_plugin/core/a.py", "backbones/b.py", "adapters/c.py"]
    for rel in ("pns_plugin/apps/cli.py", "reproductions/t.py", "pns_plugin/README.md"):
        (tmp_path / rel).write_text("changed\n")
        assert provenance.code_version(tmp_path) == v0, rel
    (tmp_path / "backbones/b.py").write_text("x = 1\n")
    assert provenance.code_version(tmp_path) != v0
    (tmp_path / "backbones/b.py").write_text("# backbones/b.py\n")
    (tmp_path / "adapters/new.py").write_text("")
    assert provenance.code_version(tmp_path) != v0


def _git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=root, check=True,
                   capture_output=True)


def test_tree_state_and_dirty_training_sources(tmp_path):
    _tree(tmp_path)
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


# ------------------------------------------------------------------------------------------- run cache
@pytest.fixture()
def code(monkeypatch):
    """Pin the code version and its cleanliness (the real tree is whatever the other sessions left)."""
    state = {"version": "v1", "clean": True}
    monkeypatch.setattr(run_cache, "_CODE", state)
    run_cache.clear_session()
    yield state
    run_cache.clear_session()


def _run(work: Path, reuse: bool = True):
    data, spec, cfg = specs_from_command(TINY)
    return run_cache.run_once(data, spec, cfg, (3, 1), work, reuse)


def test_runs_are_reused_only_at_the_same_code_from_a_clean_tree(tmp_path, code):
    first = _run(tmp_path)
    assert not first["reused"] and first["code_version"] == "v1" and first["training_sources_clean"]
    assert first["pns_train"]["pns_train_equivalent"], first["pns_train"]["differences"]
    assert _run(tmp_path)["reused"]  # same process
    run_cache.clear_session()
    again = _run(tmp_path)  # another process, clean tree: from reproduction.json
    assert again["reused"] and again["eval"] == first["eval"]
    run_cache.clear_session()
    code["version"] = "v2"  # the training code changed: a new key, a new run
    other = _run(tmp_path)
    assert not other["reused"] and other["run_dir"] != first["run_dir"] and other["eval"] == first["eval"]
    run_cache.clear_session()
    assert not _run(tmp_path, reuse=False)["reused"]


def test_a_dirty_tree_run_is_never_reused_by_another_process(tmp_path, code):
    code["clean"] = False
    first = _run(tmp_path)
    assert not first["training_sources_clean"]
    assert _run(tmp_path)["reused"]  # the process that made it (the same code in memory) shares it
    run_cache.clear_session()
    assert not _run(tmp_path)["reused"]


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path, code):
    first = _run(tmp_path)
    run_dir = Path(first["run_dir"])
    (run_dir / "reproduction.json").unlink()  # killed after the checkpoint, before the summary
    run_cache.clear_session()
    resumed = _run(tmp_path)
    assert resumed["resumed"] and not resumed["reused"] and resumed["eval"] == first["eval"]
    assert json.loads((run_dir / "run_info.json").read_text())["key_src"] == first["key_src"]


def test_the_run_key_ignores_where_the_data_lives():
    from dataclasses import replace

    data, spec, cfg = specs_from_command(TINY)
    key = run_cache.run_key(data, spec, cfg, (3, 1))
    assert run_cache.run_key(replace(data, data_root="/elsewhere"), spec, cfg, (3, 1)) == key
    assert run_cache.run_key(replace(data, seed=1), spec, cfg, (3, 1)) != key
    assert run_cache.run_key(data, spec, cfg, (3, 1), eval_split="val") != key


# ------------------------------------------------------------------------------------------- clean-tree rule
def _args(*extra):
    return argparse.Namespace(allow_dirty="--allow-dirty" in extra, smoke="--smoke" in extra)


def test_results_from_a_dirty_tree_are_refused_unless_allowed(monkeypatch):
    dirty = provenance.TreeState("a" * 40, True, ("README.md",))
    monkeypatch.setattr(flags, "tree_state", lambda: dirty)
    with pytest.raises(flags.DirtyTreeError):
        flags.check_tree(_args())
    args = _args("--allow-dirty")
    args.tree = flags.check_tree(args)
    stamp = flags.provenance_stamp(args)
    assert stamp == {"commit": "a" * 40, "tree_clean": False, "allow_dirty": True, "smoke": False,
                     "changed_files": ["README.md"]}
    clean = provenance.TreeState("b" * 40, False)
    monkeypatch.setattr(flags, "tree_state", lambda: clean)
    args = _args()
    args.tree = flags.check_tree(args)
    assert flags.provenance_stamp(args) == {"commit": "b" * 40, "tree_clean": True}


def test_a_table_script_refuses_a_dirty_tree_before_training(monkeypatch, tmp_path, capsys):
    from pns_reproductions import table5

    monkeypatch.setattr(flags, "tree_state", lambda: provenance.TreeState("a" * 40, True, ("x.py",)))
    with pytest.raises(SystemExit) as exc:
        table5.main(["--out", str(tmp_path), "--work-dir", str(tmp_path / "runs")])
    assert exc.value.code == 2 and "refusing to write results from a dirty working tree" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------- pns train commands
def _table_specs():
    """Every (label, data, spec, cfg) the tables train, at the smoke and default budgets."""
    from dataclasses import replace
    from pathlib import Path as P

    from pns_reproductions import table1
    from pns_reproductions.budgets import BUDGETS, Budget, train_config
    from pns_reproductions.datasets import eth_data
    from pns_reproductions.vehicle import laformer_spec

    root = P("/data-root")
    out = []
    for budget in (BUDGETS[("gatraj", "smoke")], table1.DEFAULT_BUDGET, BUDGETS[("gatraj", "paper")]):
        for protocol in ("gatraj", "sgan"):
            data = replace(eth_data(root, "zara2", protocol, budget.batch_size), seed=1)  # as measure() does
            for model in (*table1.MODELS, table1.FIXED):
                try:
                    spec = table1.gatraj_spec(model)
                except FormUnavailable:
                    continue
                out.append((model.label, data, spec, train_config("gatraj", budget, 1, "auto")))
    from pns_reproductions.commands import build_specs

    for budget in (BUDGETS[("laformer", "smoke")], Budget("default", 25, None, 16)):
        argv = ["--backbone", "laformer", "--dataset", "argoverse1", "--rate-hz", "2", "--data-root", str(root),
                "--batch-size", str(budget.batch_size)] + (["--limit", str(budget.limit)] if budget.limit else [])
        data = build_specs(argv + ["--seed", "2"])[0]
        overrides = [None, {}, {"top_k": 1}, {"top_k": 3}, {"distance": "l1"}, {"loss_weight": 0.1},
                     {"loss_weight": 1.0}, {"max_distance": 20.0, "field_of_view": 3.141592653589793}]
        for form in ("paper", "extended"):
            if not form_available(form):
                continue
            for o in overrides:
                pns = None if o is None else pns_config(form, **o)
                for modes in (10, 5):
                    spec = laformer_spec(data, modes, False, pns)
                    out.append((f"LAformer {form} {o}", data, spec, train_config("laformer", budget, 2, "cpu")))
    return out


def test_every_map_free_row_is_exactly_a_pns_train_command():
    options = train_options()
    for label, data, spec, cfg in _table_specs():
        info = equivalence(data, spec, cfg, out="runs/x")
        argv = info["pns_train_command"].split()[2:]
        assert argv == train_command(data, spec, cfg, "runs/x")
        needs_form_flag = form_of(spec.pns) == "paper"
        needs_loss_flag = "loss_reduction" in spec.kwargs and "--loss-reduction" not in options
        if (needs_form_flag and "--pns-form" not in options) or needs_loss_flag:
            assert not info["pns_train_equivalent"] and info["differences"], label
            continue
        assert info["pns_train_equivalent"], (label, info["differences"])
        d2, s2, c2 = specs_from_command(argv)
        assert (d2, s2.to_dict(), c2) == (data, spec.to_dict(), cfg), label


def test_a_difference_is_named():
    from dataclasses import replace

    data, spec, cfg = specs_from_command(TINY)
    info = equivalence(replace(data, eval_scenes=7), spec, cfg)
    assert not info["pns_train_equivalent"]
    assert info["differences"] == ["DataSpec.eval_scenes: run 7, pns train gives None"]


def test_commands_leave_out_fields_their_dataset_never_reads():
    """ETH/UCY's subset / protocol / min-agents appear only on ETH/UCY commands, the vehicle sets' rate /
    targets / map only on vehicle commands; each command still rebuilds exactly the same specs."""
    from pns_reproductions.commands import build_specs

    eth_only, vehicle_only = {"--subset", "--protocol", "--min-agents"}, {"--rate-hz", "--targets", "--map"}
    cases = {
        ("laformer", "argoverse1"): (["--rate-hz", "2"], vehicle_only, eth_only),
        ("gatraj", "eth_ucy"): (["--subset", "hotel"], eth_only, vehicle_only),
        ("gatraj", "world"): ([], set(), eth_only | vehicle_only),
    }
    for (backbone, dataset), (extra, present, absent) in cases.items():
        data, spec, cfg = build_specs(["--backbone", backbone, "--dataset", dataset, *extra])
        argv = train_command(data, spec, cfg, "runs/x")
        assert present <= set(argv) and not absent & set(argv), (dataset, argv)
        assert equivalence(data, spec, cfg, "runs/x")["pns_train_equivalent"], dataset
    data, spec, cfg = build_specs(["--backbone", "laformer", "--dataset", "argoverse1", "--subset", "hotel"])
    assert "--subset" in train_command(data, spec, cfg)  # set, so kept, though argoverse1 ignores it


def test_a_stored_run_is_reused_on_another_machine_without_its_work_folder(tmp_path, code):
    """The committed store (``<results>/runs/``) holds every finished clean run; a fresh work folder and process
    reuse it instead of training, and only at the same key (configuration and code version)."""
    data, spec, cfg = specs_from_command(TINY)
    store = tmp_path / "results" / "runs"
    first = run_cache.run_once(data, spec, cfg, (3, 1), tmp_path / "work_a", store=store)
    assert not first["reused"] and [p.name for p in store.iterdir()] == [Path(first["run_dir"]).name + ".json"]
    run_cache.clear_session()
    again = run_cache.run_once(data, spec, cfg, (3, 1), tmp_path / "work_b", store=store)  # no run folder there
    assert again["reused"] and again["reused_from"] and again["eval"] == first["eval"]
    assert not (tmp_path / "work_b").exists() or not any((tmp_path / "work_b").iterdir())
    run_cache.clear_session()
    code["version"] = "v2"  # other training code: not reused
    assert not run_cache.run_once(data, spec, cfg, (3, 1), tmp_path / "work_b", store=store)["reused"]
    run_cache.clear_session()
    code.update(version="v3", clean=False)  # a dirty tree's run is not stored
    before = sorted(p.name for p in store.iterdir())
    run_cache.run_once(data, spec, cfg, (3, 1), tmp_path / "work_c", store=store)
    assert sorted(p.name for p in store.iterdir()) == before


def test_finished_run_reads_a_stored_run_and_never_trains(tmp_path, code, monkeypatch):
    """``--reuse-only``'s lookup: the store's record of this key, ``None`` for another seed, no training."""
    data, spec, cfg = specs_from_command(TINY)
    store = tmp_path / "results" / "runs"
    first = run_cache.run_once(data, spec, cfg, (3, 1), tmp_path / "work_a", store=store)
    run_cache.clear_session()

    def no_training(*a, **k):
        raise AssertionError("finished_run trained")

    import pns_plugin.engine.run as engine_run
    monkeypatch.setattr(engine_run, "run_training", no_training)
    got = run_cache.finished_run(data, spec, cfg, (3, 1), tmp_path / "work_b", store=store)
    assert got is not None and got["reused"] and got["eval"] == first["eval"]
    other = replace(cfg, seed=cfg.seed + 1)
    assert run_cache.finished_run(data, spec, other, (3, 1), tmp_path / "work_b", store=store) is None
    assert run_cache.finished_run(data, spec, cfg, (3, 1), tmp_path / "work_c", store=None) is not None  # session
    run_cache.clear_session()
    assert run_cache.finished_run(data, spec, cfg, (3, 1), tmp_path / "work_c", store=None) is None


def test_a_validation_selected_run_is_re_evaluated_from_best_pt():
    from pns_reproductions.commands import eval_command

    assert eval_command("runs/x", "test", (20, 1), "per_agent", "best.pt").startswith("pns eval runs/x/best.pt")
    assert run_cache._evaluated(argparse.Namespace(val_every=1)) == "best.pt"
    assert run_cache._evaluated(argparse.Namespace(val_every=0)) == "last.pt"
