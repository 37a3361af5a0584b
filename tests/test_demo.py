"""Functional test of the main job: on the predecessor world, GATraj+PnS beats GATraj on minFDE_20.

The test trains both models on three seeds (world, initialisation and batch order all follow the
seed) with :data:`TEST_BUDGET`: D = 24, 320 training scenes of a world like the demo's but with one
or two corridors per scene and no forks, speed changes or distractors (cheaper steps, the same
predecessor structure), 10 epochs x 20 steps of 16 scenes, Adam 8e-3, λ = 0.01, and a 240-scene test
split. The six trainings share a pool of two 1-thread processes.

Measured on the 2-core CPU (49 s for all six trainings, including the process start and the
evaluations; 57 s in a fresh-clone CI run on a busier machine): GATraj+PnS lowered minFDE_20 by
10.1 / 11.9 / 6.2 % on seeds 0 / 1 / 2 (GATraj 0.924 / 0.922 / 0.908 m -> 0.830 / 0.812 / 0.852 m),
minFDE_1 by 47.8 / 29.7 / 37.5 %, and traced the Eq. 8 predecessor with 78-79 % top-1 accuracy.
The asserted margins are about half the smallest measured gains: minFDE_20 at least 3 % lower on
every seed (and 5 % on average), minFDE_1 at least 15 % lower, tracing accuracy at least 60 %.
"""

import json

import pytest
import torch

from pns_plugin.apps.demo import DEMO_WORLD, DemoConfig, compare_seeds, run_demo

SEEDS = (0, 1, 2)
TEST_WORLD = {**DEMO_WORLD, "corridors_per_scene": (1, 2), "bend_angle": (20.0, 170.0), "fork_prob": 0.0,
              "branch_speed_factor": (1.0, 1.0), "distractors": (0, 0), "no_predecessor_prob": 0.05}
TEST_BUDGET = dict(epochs=10, scenes=320, test_scenes=240, batch_size=16, lr=8e-3, hidden_dim=24, loss_weight=0.01,
                   world=TEST_WORLD, progress=False)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    return compare_seeds(DemoConfig(out=str(tmp_path_factory.mktemp("demo_seeds")), **TEST_BUDGET), SEEDS)


@pytest.mark.slow
def test_pns_beats_gatraj_on_min_fde20_across_seeds(results):
    gains = []
    for seed in SEEDS:
        base, pns = results[seed]["GATraj"]["eval"], results[seed]["GATraj+PnS"]["eval"]
        gain20 = 1 - pns["minFDE_20"] / base["minFDE_20"]
        gain1 = 1 - pns["minFDE_1"] / base["minFDE_1"]
        gains.append(gain20)
        print(f"seed {seed}: minFDE_20 {base['minFDE_20']:.3f} -> {pns['minFDE_20']:.3f} ({100 * gain20:+.1f} %), "
              f"minFDE_1 {base['minFDE_1']:.3f} -> {pns['minFDE_1']:.3f}, tracing {pns['pns_top1_acc']:.2f}")
        assert gain20 >= 0.03, f"seed {seed}: PnS lowered minFDE_20 by only {100 * gain20:.1f} % (want >= 3 %)"
        assert gain1 >= 0.15, f"seed {seed}: PnS lowered minFDE_1 by only {100 * gain1:.1f} % (want >= 15 %)"
        assert pns["pns_top1_acc"] >= 0.6  # chance is about 1 / (number of neighbours), 0.2-0.3 here
        assert base["num_agents"] == pns["num_agents"] > 1000  # both evaluated on the same test split
    assert sum(gains) / len(gains) >= 0.05


def test_seeds_give_different_worlds_and_runs(results):
    fde = {seed: results[seed]["GATraj"]["eval"]["minFDE_20"] for seed in SEEDS}
    assert len(set(fde.values())) == len(SEEDS)
    for seed in SEEDS:
        assert results[seed]["GATraj+PnS"]["checkpoint"].endswith(f"seed{seed}/GATraj_PnS/last.pt")


def test_quick_demo_writes_table_figures_and_checkpoints(tmp_path, capsys):
    summary = run_demo(DemoConfig.quick(out=str(tmp_path), scenes=48, epochs=1, batch_size=16, hidden_dim=16,
                                        progress=False))
    printed = capsys.readouterr().out
    assert "| GATraj+PnS |" in printed and "improvement" in printed and str(tmp_path) in printed
    assert "trivial tracers against the same Eq. 8 labels: CV-Eq.8 " in printed  # beside the tracing accuracy
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved["metrics"]) == {"GATraj", "GATraj+PnS"}
    assert {"minFDE_20", "minFDE_1", "minADE_20", "minADE_1"} <= set(saved["improvement_percent"])
    assert saved["budget"]["hidden_dim"] == 16 and saved["budget"]["loss_weight"] == 0.01
    for name in ("scene_predictions.png", "predecessor_heatmap.png", "training_curves.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    for run in ("GATraj", "GATraj_PnS"):
        assert (tmp_path / run / "last.pt").exists() and (tmp_path / run / "metrics.csv").exists()
    assert torch.isfinite(torch.tensor(summary["metrics"]["GATraj+PnS"]["minFDE_20"]))


def test_quick_demo_with_laformer_on_target_samples(tmp_path, capsys):
    summary = run_demo(DemoConfig.quick(out=str(tmp_path), backbone="laformer", scenes=24, epochs=1, hidden_dim=16,
                                        progress=False))
    printed = capsys.readouterr().out
    assert "| LAformer+PnS |" in printed and "target samples" in printed and "--backbone laformer" in printed
    assert set(summary["metrics"]) == {"LAformer", "LAformer+PnS"} and summary["world"]["dataset"] == "world_targets"
    # every agent of the test world is a target once: as many predictions as GATraj makes on that world
    assert summary["world"]["test_agents"] == summary["metrics"]["LAformer"]["num_agents"] > 0
    assert 0.0 <= summary["metrics"]["LAformer+PnS"]["pns_top1_acc"] <= 1.0
    assert 0.0 <= summary["metrics"]["LAformer+PnS"]["world_pred_acc"] <= 1.0  # against the generator's truth
    for name in ("scene_predictions.png", "predecessor_heatmap.png", "training_curves.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert (tmp_path / "LAformer_PnS" / "last.pt").exists()


def test_demo_config_defaults_follow_the_backbone():
    assert (DemoConfig().epochs, DemoConfig().scenes, DemoConfig().batch_size) == (20, 1200, 16)
    laf = DemoConfig(backbone="laformer", epochs=3)
    assert (laf.epochs, laf.scenes, laf.batch_size) == (3, 600, 32)
    with pytest.raises(ValueError, match="unknown backbone"):
        DemoConfig(backbone="trajectron")
