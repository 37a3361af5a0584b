"""The paper's tables as specs on the runner: the committed evidence rebuilt from its records equals what is
committed, every committed results file's runs are the runs its spec plans, every row is exactly a ``pns train``
command, the clean-tree rule, and no machine path in any committed record or results file."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
from pns_reproductions import tables
from test_recipes import _reproduction_jobs

from pns_plugin.experiments.store import RunStore, run_folder_name

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "reproductions" / "results"
#: What a rebuild may change: the commit it ran at, its command and paths, the machine, the wall time.
VOLATILE = re.compile(r"(\.provenance(\.\w+)?|\.git_commit|\.setup\.command|pns_train_command|pns_eval_command|"
                      r"torch_build|^\.wall_s|\.setup\.tree|\.commit)$")


def _argv(data: dict, name: str) -> list[str]:
    """A committed results file's own command, as its table's arguments (with ``--name`` for a renamed file)."""
    words = tables.portable_argv(shlex.split(data["setup"]["command"].split("  (=")[0])[3:])
    return words + (["--name", name] if name != f"table{data['table']}" and "--name" not in words else [])


def _diff(a, b, path="", out=None) -> list[str]:
    """Paths where two JSON values differ (floats within 1e-9 relative are equal: the t quantiles' last digits)."""
    out = [] if out is None else out
    if VOLATILE.search(path):
        return out
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            _diff(a.get(k), b.get(k), f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for x, y in zip(a, b):
            _diff(x, y, f"{path}[]", out)
    elif isinstance(a, float) and isinstance(b, float):
        if abs(a - b) > 1e-9 * max(abs(a), abs(b)):
            out.append(f"{path}: {a!r} vs {b!r}")
    elif a != b:
        out.append(f"{path}: {str(a)[:120]!r} vs {str(b)[:120]!r}")
    return out


@pytest.mark.parametrize("name", ["table6", "table8"])
def test_a_committed_table_rebuilt_from_its_records_equals_the_committed_file(name, tmp_path):
    """``pns reproduce N --reuse-only`` from the committed records alone (no training, no data): the rebuilt JSON
    equals the committed one but for commit, command and machine fields, and so does the Markdown line by line
    (the records' numerics version is pinned: the fingerprint ledger carries them to the code of the day)."""
    committed = json.loads((RESULTS / f"{name}.json").read_text())
    out = tmp_path / "results"
    (out / "runs").mkdir(parents=True)
    for f in ("baselines.json",):
        shutil.copy(RESULTS / f, out / f)
    runs = [run for row in committed["rows"] for run in (row.get("protocol_card") or {}).get("runs", [])]
    versions = set()
    for run in runs:
        shutil.copy(RESULTS / "runs" / f"{run['run_id']}.json", out / "runs")
        # the code version the file was made at: the records' own, or the one the ledger carried them over to
        versions.add((run.get("carried_over") or {}).get("to_code_version") or json.loads(json.loads(
            (RESULTS / "runs" / f"{run['run_id']}.json").read_text())["key_src"])["code_version"])
    (version,) = versions
    from pns_reproductions.fingerprint import ledger

    book = ledger()  # the committed fingerprint ledger: which code versions compute the records' numbers
    store = RunStore(tmp_path / "work", out / "runs", command_dir=tables.COMMAND_DIR, code_version=version,
                     clean=True, numerics=book.numerics, carry_over=book.carry_over)
    assert tables.run_table(committed["table"], _argv(committed, name) + ["--out", str(out), "--allow-dirty"],
                            store=store) == 0
    rebuilt = json.loads((out / f"{name}.json").read_text())
    assert _diff(committed, rebuilt) == []
    keep = re.compile(r"^- \*\*(git commit|tree|command)\*\*|^Wall time of this script|see `pns_")
    normal = re.compile(r"git commit [0-9a-f]{40}(\+dirty)?|cpu_capability=\w+|`pns train [^`]*`")
    lines = [[normal.sub("", line) for line in text.splitlines() if not keep.search(line)]
             for text in ((RESULTS / f"{name}.md").read_text(), (out / f"{name}.md").read_text())]
    assert lines[0] == lines[1]


def _current_files() -> list[Path]:
    effects = json.loads((RESULTS / "effects.json").read_text())
    files = []
    for path in sorted(RESULTS.glob("table*.json")):
        data = json.loads(path.read_text())
        if not path.stem.endswith("_curves") and (data.get("provenance") or {}).get("commit") == effects["commit"]:
            files.append(path)
    return files


def test_every_current_results_file_cites_exactly_the_runs_its_spec_plans(tmp_path):
    """For each committed results file of the evidence's commit, its spec under its own command plans runs whose
    keys are the committed records it cites, plus one per seed it names as not run (no training: the
    configurations, byte for byte)."""
    files = [p for p in _current_files() if json.loads(p.read_text())["table"] != 9]
    assert len(files) >= 10
    for folder in ("argoverse1_forecasting_subset/data", "argoverse1_navmap_osm", "eth_ucy_srlstm"):
        (tmp_path / folder).mkdir(parents=True)
    for path in files:
        data = json.loads(path.read_text())
        cited = {run["run_id"] for row in data["rows"] for run in (row.get("protocol_card") or {}).get("runs", [])}
        jobs = _reproduction_jobs(data["table"], _argv(data, path.stem) + ["--data-root", str(tmp_path)])
        planned = set()
        for job in jobs:
            version = json.loads(json.loads((RESULTS / "runs" / f"{next(iter(cited))}.json").read_text())["key_src"])
            store = RunStore(Path("unused"), code_version=version["code_version"], clean=True)
            planned.add(run_folder_name(job.spec, store.key(job)))
        words = _argv(data, path.stem)
        seeds = []
        for w in words[words.index("--seeds") + 1:] if "--seeds" in words else ["0"]:
            if not w.isdigit():
                break
            seeds.append(int(w))
        # a row that an earlier runner read from another results file (``reused_from``: Table 3's paper rows from
        # table1.json, at 85a949c) kept that file's seeds but not its seeds_not_run: the command's other seeds
        left_out = sum(len(set(seeds) - set(card["seeds"])) if "reused_from" in card else
                       len(card.get("seeds_not_run", [])) for card in (row.get("protocol_card") or {}
                                                                        for row in data["rows"]))
        assert cited <= planned and len(planned - cited) == left_out, path.name


def test_every_table_row_is_exactly_a_pns_train_command(tmp_path):
    """At the smoke, default, paper and recipe budgets, each run of each table rebuilds its specs from its
    generated ``pns train`` command."""
    from pns_plugin.apps.train_flags import FLAGS

    for folder in ("argoverse1_forecasting_subset/data", "argoverse1_navmap_osm", "eth_ucy_srlstm", "eth_ucy_sgan"):
        (tmp_path / folder).mkdir(parents=True)
    root = ["--data-root", str(tmp_path)]
    for number in (1, 2, 5, 6, 7, 8, 10):
        for budget in ([], ["--smoke"], ["--paper-budget"], ["--recipe"]):
            extra = ["--dataset", "argoverse1"] if number == 2 else ["--protocol", "sgan"] if number == 1 and \
                budget == [] else []
            for job in _reproduction_jobs(number, budget + extra + root):
                info = FLAGS.equivalence(job.data, job.spec, job.cfg, out="runs/x", portable=True)
                assert info["pns_train_equivalent"], (number, budget, info["differences"])
                assert FLAGS.parse(shlex.split(info["pns_train_command"])[2:])[1].to_dict() == job.spec.to_dict()


def test_a_table_refuses_a_dirty_tree_before_training(monkeypatch, tmp_path, capsys):
    from pns_reproductions import table5

    from pns_plugin.experiments.provenance import TreeState

    monkeypatch.setattr(tables, "tree_state", lambda: TreeState("a" * 40, True, ("x.py",)))
    with pytest.raises(SystemExit) as exc:
        table5.main(["--out", str(tmp_path), "--work-dir", str(tmp_path / "runs")])
    assert exc.value.code == 2 and "refusing to write results from a dirty working tree" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------------ portable paths
_MACHINE = re.compile(r"/(work|tmp|root|home)/")
#: The commit before the path migration (its records still held this machine's paths).
BEFORE_MIGRATION = "7954efe54506d385c73811116620c1a7d33f22c0"


def test_no_committed_record_or_results_file_names_a_machine_path():
    found = [p.relative_to(REPO).as_posix() for p in sorted(RESULTS.rglob("*")) if p.suffix in (".json", ".md")
             and _MACHINE.search(p.read_text())]
    assert found == [], found
    from pns_reproductions.portable import main

    assert main(["--check"]) == 0


def test_no_tracked_file_outside_tests_names_a_machine_path():
    """Code, docs, specs, results, records, benchmarks: no tracked file outside ``tests/`` holds an absolute path of
    this machine (``git grep``, which reads every tracked file, binary ones included)."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: no list of tracked files")
    grep = subprocess.run(["git", "grep", "-nE", _MACHINE.pattern, "--", ":!tests"], cwd=REPO, capture_output=True,
                          text=True)
    assert grep.returncode == 1, grep.stdout[:2000] or grep.stderr  # 1: nothing found; 0: found; > 1: git failed


def test_the_migration_changed_only_the_path_fields_of_every_record():
    """Every committed record against its content before the migration: only ``run_dir``, ``data_spec.data_root``,
    the ``pns train`` / ``pns eval`` commands and the seal differ, and each is the portable form of the old one;
    a record that a bit-identical rerun gave its per-target errors later (``pns reproduce verify
    --keep-per-target``: ``per_target`` with ``per_target_added``, sealed again) differs by those two fields too."""
    from pns_reproductions.portable import RECORD_FIELDS, portable_record

    from pns_plugin.experiments.records import SEAL, seal

    added = ("per_target", "per_target_added")

    git = subprocess.run(["git", "cat-file", "-e", f"{BEFORE_MIGRATION}^{{commit}}"], cwd=REPO, capture_output=True)
    if git.returncode != 0:
        pytest.skip(f"the pre-migration commit {BEFORE_MIGRATION} is not in this checkout's history")
    records = sorted((RESULTS / "runs").glob("*.json"))
    assert len(records) >= 160
    for path in records:
        rel = path.relative_to(REPO).as_posix()
        new = json.loads(path.read_text())
        if subprocess.run(["git", "cat-file", "-e", f"{BEFORE_MIGRATION}:{rel}"], cwd=REPO,
                          capture_output=True).returncode != 0:  # made after the migration: born portable
            assert new == portable_record(new), path.name
            continue
        old = json.loads(subprocess.run(["git", "show", f"{BEFORE_MIGRATION}:{rel}"], cwd=REPO, capture_output=True,
                                        check=True, text=True).stdout)
        if "per_target_added" in new:  # only a record that kept none can gain them, and only with both fields
            assert not any(k in old for k in added) and all(k in new for k in added), path.name
            assert new == seal(new), path.name
            new = seal({k: v for k, v in new.items() if k not in added and k != SEAL})
        flat_old, flat_new = _flat(old), _flat(new)
        changed = {k for k in set(flat_old) | set(flat_new) if flat_old.get(k) != flat_new.get(k)}
        assert changed <= set(RECORD_FIELDS), (path.name, sorted(changed - set(RECORD_FIELDS)))
        assert new == portable_record(old), path.name


def _flat(value, prefix=""):
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else k))
        return out
    return {prefix: json.dumps(value, sort_keys=True)}
