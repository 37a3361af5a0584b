"""``pns reproduce dose`` (issue 36, item 7): the world's ``no_predecessor_prob`` reaches the generated world, the
driver writes its three files on a tiny setting, a finished run is reused (and an interrupted one resumed), and its
effects are the paired computation done by hand (Student t from scipy, not the package's own quantile)."""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import pytest

from pns_plugin.apps.demo import DEMO_WORLD, DemoConfig, ablation_specs
from pns_plugin.data.world.entries import world_split
from pns_plugin.data.world.scene import ROLE_KEY_PREDECESSOR, ROLE_KEY_SUCCESSOR

PROBS, SEEDS = (1.0, 0.1), (0, 1, 2)
ARGS = ["--smoke", "--probs", *map(str, PROBS), "--seeds", *map(str, SEEDS), "--rows", "gatraj", "paper",
        "--jobs", "0", "--threads", "0"]


def test_no_predecessor_prob_reaches_the_generated_scenes():
    data = ablation_specs(DemoConfig(scenes=60, progress=False, no_predecessor_prob=1.0))[0]
    assert data.world == {**DEMO_WORLD, "no_predecessor_prob": 1.0, "num_scenes": 60}
    world = world_split(data, "train")
    assert world.num_windows == 60 and not world.has_predecessor.any()
    assert not (world.role == ROLE_KEY_PREDECESSOR).any()  # nobody walked past the turn before the successor
    assert (world.role == ROLE_KEY_SUCCESSOR).sum() >= 60 * DEMO_WORLD["corridors_per_scene"][0]
    # p = 0: every scene has its predecessors; unset: the demo's world, unchanged
    assert world_split(ablation_specs(DemoConfig(scenes=60, progress=False, no_predecessor_prob=0.0))[0],
                       "train").has_predecessor.all()
    default = ablation_specs(DemoConfig(scenes=60, progress=False))[0]
    assert default.world == {**DEMO_WORLD, "num_scenes": 60}
    with_demo_value = ablation_specs(DemoConfig(scenes=60, progress=False, no_predecessor_prob=0.1))[0]
    assert with_demo_value.to_dict() == default.to_dict()  # the demo's own value: the very same runs


def test_bad_no_predecessor_prob_is_one_line(tmp_path, capsys):
    from pns_plugin.apps.cli import main

    assert main(["demo", "--quick", "--no-predecessor-prob", "1.5", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "DemoConfig.no_predecessor_prob" in err[0] and "1.5" in err[0]
    assert main(["reproduce", "dose", "--smoke", "--seeds", "0", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at least 3" in err[0]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    from pns_reproductions.dose_response import main

    root = tmp_path_factory.mktemp("dose")
    assert main([*ARGS, "--out", str(root / "out"), "--work-dir", str(root / "work")]) == 0
    return root, json.loads((root / "out" / "dose_response.json").read_text())


def test_driver_writes_the_three_files(sweep):
    root, payload = sweep
    out = root / "out"
    assert (out / "dose_response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "dose_response.md").read_text()
    for text in ("pns reproduce dose --smoke", "seeds [0, 1, 2]", payload["provenance"]["commit"],
                 payload["machine"]["cpu"], "| paper form vs GATraj |"):
        assert text in md
    assert payload["probs"] == list(PROBS) and payload["seeds"] == list(SEEDS)
    for p in ("1", "0.1"):
        probe = payload["probe"][p]
        assert len(probe["verdicts"]) == 3 and 0.0 <= probe["p_real_below_null_mean"] <= 1.0
        assert set(probe["per_seed"]["0"]["tracers"]) >= {"cv_eq8", "chance"}
        assert f"| {p} | {probe['p_real_below_null_mean']:.3f} [" in md
        for row in ("gatraj", "paper"):
            assert all(math.isfinite(payload["runs"][p][row][str(s)]["eval"]["minFDE_20"]) for s in SEEDS)
    # every run of p = 1.0 and p = 0.1 saw its own world: the probe's worlds differ
    assert payload["probe"]["1"]["per_seed"]["0"] != payload["probe"]["0.1"]["per_seed"]["0"]


def test_effects_match_a_paired_computation_by_hand(sweep):
    from scipy import stats

    _, payload = sweep
    assert len(payload["effects"]) == len(PROBS) * 1 * 2  # one comparison, two metrics
    for e in payload["effects"]:
        runs = payload["runs"][f"{e['p']:g}"]
        base = [runs["gatraj"][str(s)]["eval"][e["metric"]] for s in SEEDS]
        treat = [runs["paper"][str(s)]["eval"][e["metric"]] for s in SEEDS]
        changes = [100.0 * (t - b) / b for b, t in zip(base, treat)]
        mean = sum(changes) / 3
        half = stats.t.ppf(0.975, 2) * statistics.stdev(changes) / math.sqrt(3)
        assert e["comparison"] == "paper form vs GATraj" and e["n"] == 3
        assert e["relative_change_mean"] == pytest.approx(mean, abs=1e-9)
        assert e["ci95"] == pytest.approx([mean - half, mean + half], abs=1e-6)
        lo, hi = mean - half, mean + half
        assert e["verdict"] == ("confirmed" if hi < 0 else "contradicted" if lo > 0 else "inconclusive")


def test_a_finished_run_is_reused_and_an_interrupted_one_resumed(sweep, tmp_path, monkeypatch):
    from pns_reproductions.dose_response import finished, main, plan

    import pns_plugin.engine.run as engine_run

    root, first = sweep
    work = root / "work"

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was trained again")

    with monkeypatch.context() as m:
        m.setattr(engine_run, "run_training", no_training)
        assert main([*ARGS, "--out", str(tmp_path / "again"), "--work-dir", str(work)]) == 0
    again = json.loads((tmp_path / "again" / "dose_response.json").read_text())
    assert all(r["reused"] for rows in again["runs"].values() for seeds in rows.values() for r in seeds.values())
    assert again["effects"] == first["effects"]
    # another configuration (here: another training-code version) is never taken for a finished run
    from pns_plugin.apps.demo import ABLATION_SMOKE

    job = plan(DemoConfig(progress=False, threads=1, **ABLATION_SMOKE), [1.0], [0], ["paper"], work)[0]
    assert finished(job) is not None
    assert finished({**job, "config": {**job["config"], "code_version": "0" * 16}}) is None
    # an interrupted run (no dose_run.json, its last.pt and start record there) continues with --resume
    (Path(job["dir"]) / "dose_run.json").unlink()
    assert main([*ARGS, "--resume", "--out", str(tmp_path / "resumed"), "--work-dir", str(work)]) == 0
    resumed = json.loads((tmp_path / "resumed" / "dose_response.json").read_text())
    run = resumed["runs"]["1"]["paper"]["0"]
    assert run["resumed"] and not run["reused"]
    assert run["eval"] == first["runs"]["1"]["paper"]["0"]["eval"]
