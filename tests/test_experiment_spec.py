"""An experiment as data: the TOML spec (its errors name the file and the key) and ``pns experiment`` on the worked
example, end to end: effects with CIs, the competence gate and verdicts, the table, the figure and the probe."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pns_plugin.experiments.spec import SpecError, load

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "experiment_world.toml"
MINIMAL = """
[experiment]
ks = [6, 1]
options = { backbone = "gatraj", dataset = "world" }
[recipes.default]
epochs = 1
[[arms]]
name = "A"
[[arms]]
name = "B"
pns = {}
[[effects]]
baseline = "A"
treatment = "B"
metrics = ["minADE_6"]
expected = "decrease"
"""


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_spec_reads_into_arms_effects_and_recipes(tmp_path):
    e = load(_spec(tmp_path, MINIMAL))
    assert e.name == "spec" and [a.name for a in e.arms] == ["A", "B"] and e.arms[0].pns is None
    assert e.arms[1].pns == {} and e.arms[1].forms == ("extended",)
    (effect,) = e.effects
    assert (effect.comparison, effect.baseline, effect.treatment, effect.expected) == ("B vs A", "A", "B", "decrease")
    assert e.recipes["default"].epochs == 1 and e.ks == (6, 1) and e.options["dataset"] == "world"


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('dataset = "world"', 'datset = "world"'),
     r"spec\.toml: experiment\.options\.datset: not a pns train option"),
    (lambda t: t.replace('treatment = "B"', 'treatment = "C"'),
     r"spec\.toml: effects\[0\]\.treatment: no arm named 'C'"),
    (lambda t: t.replace("epochs = 1", 'epochs = "one"'), r"spec\.toml: recipes\.default\.epochs: expected an integer"),
    (lambda t: t.replace('expected = "decrease"', 'expected = "lower"'), r"effects\[0\]\.expected: expected one of"),
    (lambda t: t.replace("pns = {}", "pns = { top_k = 2, num_heads = 8 }"),
     r"arms\[1\]\.pns\.num_heads: not a pns train"),
    (lambda t: t + "\n[[arms]]\nname = 'X'\ncolour = 'red'\n", r"arms\[2\]\.colour: unknown key"),
    (lambda t: t.replace("ks = [6, 1]", ""), r"experiment\.ks: the K values every run is evaluated at"),
    (lambda t: t.replace("[[arms]]", "[arms", 1), r"spec\.toml: not valid TOML"),
])
def test_a_bad_spec_is_one_error_naming_the_file_and_the_key(tmp_path, edit, message):
    with pytest.raises(SpecError, match=message):
        load(_spec(tmp_path, edit(MINIMAL)))


def test_a_spec_extends_another_key_by_key(tmp_path):
    _spec(tmp_path, MINIMAL, "base.toml")
    e = load(_spec(tmp_path, 'extends = "base.toml"\n[experiment]\nseeds = [0, 1, 2]\n[recipes.default]\nepochs = 3\n'))
    assert e.seeds == (0, 1, 2) and e.recipes["default"].epochs == 3 and [a.name for a in e.arms] == ["A", "B"]
    _spec(tmp_path, 'extends = "loop.toml"\n', "loop.toml")
    with pytest.raises(SpecError, match="cycle"):
        load(tmp_path / "loop.toml")


def test_every_option_is_a_pns_train_flag_and_every_run_its_command(tmp_path):
    """The runner builds each run's specs through pns train's own reader: its command rebuilds them."""
    from pns_plugin.apps.train_flags import FLAGS
    from pns_plugin.experiments.runner import Params, Runner
    from pns_plugin.experiments.store import RunStore

    runner = Runner(load(_spec(tmp_path, MINIMAL)), Params(seeds=(0, 1)), RunStore(tmp_path, code_version="v",
                                                                                    clean=True))
    jobs = [job for item in runner.plan() for _, _, job in item["jobs"]]
    assert len(jobs) == 4 and {j.cfg.seed for j in jobs} == {0, 1}
    for job in jobs:
        assert FLAGS.equivalence(job.data, job.spec, job.cfg)["pns_train_equivalent"]


def test_pns_experiment_runs_the_worked_example_end_to_end(tmp_path, capsys, monkeypatch):
    """``pns experiment examples/experiment_world.toml``: six runs, the table, baselines.json (the gate),
    effects.json with each effect's CI and verdict, the figure and the probe; the effects printed."""
    from pns_plugin.apps.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["experiment", str(EXAMPLE), "--out", "out", "--work-dir", "runs"]) == 0
    printed = capsys.readouterr().out
    out = tmp_path / "out"
    effects = json.loads((out / "effects.json").read_text())["effects"]
    assert [e["metric"] for e in effects] == ["minADE_6", "minFDE_6"]
    for e in effects:
        assert e["seeds"] == [0, 1, 2] and e["ci_seeds"] == 3 and e["expected"] == "decrease"
        assert e["competent_baseline"] is not None and e["verdict"] in (
            "confirmed", "contradicted", "inconclusive", "not competent")
        lo, hi = e["ci95"]
        line = (f"GATraj+PnS vs GATraj  {e['metric']}  {e['relative_change_mean']:+.1f} % [{lo:+.1f}, {hi:+.1f}] "
                f"(n = 3)")
        assert line in printed and e["verdict"] in printed
    table = json.loads((out / "experiment_world.json").read_text())
    assert [r["row"] for r in table["rows"]] == ["GATraj", "GATraj+PnS"]
    assert all(r["status"] == "measured" and len(r["protocol_card"]["runs"]) == 3 for r in table["rows"])
    command = table["rows"][1]["protocol_card"]["runs"][0]["pns_train_command"]
    assert command.startswith("pns train --backbone gatraj --dataset world") and "--out runs/" in command
    assert not re.search(r"(^|\s)/", command)  # no absolute path
    for name in ("experiment_world.md", "baselines.json", "effects.png", "probe/probe.json"):
        assert (out / name).is_file(), name
    from pns_plugin.experiments.provenance import training_sources_dirty

    clean = not training_sources_dirty()  # runs of uncommitted training code are never reused elsewhere
    assert len(list((out / "runs").glob("*.json"))) == (6 if clean else 0)
    # again, reuse-only: nothing trains; the same numbers come back (from a committed tree)
    assert main(["experiment", str(EXAMPLE), "--out", "out", "--work-dir", "runs", "--reuse-only", "--no-probe",
                 "--no-baselines"]) == 0
    again = json.loads((out / "experiment_world.json").read_text())
    if clean:
        assert again["effect_entries"][0]["treatment"] == table["effect_entries"][0]["treatment"]
    else:
        assert all(r["status"].startswith("not run: no seed of [0, 1, 2] has a finished run") for r in again["rows"])


OWN_PACKAGE = '''
import dataclasses

from pns_plugin.data.catalog import get_dataset, register_dataset
from pns_plugin.engine.models import register_backbone

register_backbone("my_model", "pns_backbones.gatraj:GATraj")   # any module a registered adapter claims
register_dataset(dataclasses.replace(get_dataset("world"), name="my_world"))
'''


def test_pns_experiment_runs_a_users_registered_model_and_dataset(tmp_path, monkeypatch, capsys):
    """The spec's ``code`` packages are imported first (their registrations take effect), their sources join the
    run key, a backbone without a published preset trains with the TrainConfig defaults, and each run's
    ``pns train`` command names the user's backbone and dataset."""
    from pns_plugin.apps.cli import main
    from pns_plugin.data import catalog
    from pns_plugin.engine import models

    for registry, name in ((models.BACKBONES, "my_model"), (catalog._registered, "my_world")):
        monkeypatch.setitem(registry, name, None)  # undone after the test (the package's import sets it)
        monkeypatch.delitem(registry, name)
    (tmp_path / "my_pns_pkg").mkdir()
    (tmp_path / "my_pns_pkg" / "__init__.py").write_text(OWN_PACKAGE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    text = MINIMAL.replace('options = { backbone = "gatraj", dataset = "world" }',
                           'code = ["my_pns_pkg"]\nseeds = [0, 1, 2]\nmetrics = ["minADE_6"]\noptions = { backbone = '
                           '"my_model", dataset = "my_world", world_scenes = 12, eval_scenes = 4, hidden_dim = 16, '
                           'num_modes = 6 }')
    text = text.replace("epochs = 1", "epochs = 1\nmax_steps_per_epoch = 2\nbatch_size = 4")
    spec = _spec(tmp_path, text, "own.toml")
    assert main(["experiment", str(spec), "--out", "out", "--work-dir", "runs", "--no-probe"]) == 0
    table = json.loads((tmp_path / "out" / "own.json").read_text())
    assert [r["status"] for r in table["rows"]] == ["measured", "measured"]
    command = table["rows"][1]["protocol_card"]["runs"][0]["pns_train_command"]
    assert "--backbone my_model --dataset my_world" in command
    effects = json.loads((tmp_path / "out" / "effects.json").read_text())["effects"]
    assert [e["metric"] for e in effects] == ["minADE_6"] and e_ci(effects[0])
    assert "B vs A  minADE_6" in capsys.readouterr().out


def e_ci(entry) -> bool:
    lo, hi = entry["ci95"]
    return lo <= entry["relative_change_mean"] <= hi
