"""Functional test of the main job: on the predecessor world, GATraj+PnS beats GATraj.

Measured (CPU, same seed/data/budget for both models; see the issue note for the full table):
with this test's budget (D = 32, 400 scenes, 12 epochs x 25 steps of 16 scenes) GATraj+PnS lowers
minFDE_1 by 18.2 / 18.9 / 13.5 % on seeds 0 / 1 / 2 and minFDE_20 by 2.0 / 2.9 / -0.5 %; the demo's
default budget (D = 64, 750 steps) lowers minFDE_20 by about 15 % and minFDE_1 by about 28 %. The
minFDE_20 gain grows with training, so at this short budget the test asserts the robust minFDE_1
margin (9 %, about half the smallest measured gain, for headroom), that minFDE_20 gets no worse than
3 % on any seed and is lower on average, and that the tracer finds the true predecessor far above
chance.
"""

import json

import pytest
import torch

from pns_plugin.demo import DemoConfig, compare, run_demo

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = {}
    for seed in SEEDS:
        cfg = DemoConfig(out=str(tmp_path_factory.mktemp(f"demo{seed}")), epochs=12, scenes=400, batch_size=16,
                         lr=3e-3, seed=seed, progress=False, hidden_dim=32)
        out[seed] = compare(cfg, verbose=False)
    return out


@pytest.mark.slow
def test_pns_beats_gatraj_on_the_predecessor_world(results):
    fde20_gains = []
    for seed, res in results.items():
        base, pns = res["GATraj"]["eval"], res["GATraj+PnS"]["eval"]
        gain1 = 1 - pns["minFDE_1"] / base["minFDE_1"]
        fde20_gains.append(1 - pns["minFDE_20"] / base["minFDE_20"])
        print(f"seed {seed}: minFDE_20 {base['minFDE_20']:.3f} -> {pns['minFDE_20']:.3f}, "
              f"minFDE_1 {base['minFDE_1']:.3f} -> {pns['minFDE_1']:.3f}, tracing {pns['pns_top1_acc']:.2f}")
        assert gain1 >= 0.09, f"seed {seed}: PnS lowered minFDE_1 by only {100 * gain1:.1f} %"
        assert fde20_gains[-1] > -0.03, f"seed {seed}: PnS raised minFDE_20 by {-100 * fde20_gains[-1]:.1f} %"
        assert pns["pns_top1_acc"] >= 0.5  # chance is ~1/degree (about 0.1-0.2 here)
    assert sum(fde20_gains) / len(fde20_gains) > 0.0


def test_quick_demo_writes_table_figures_and_checkpoints(tmp_path, capsys):
    summary = run_demo(DemoConfig.quick(out=str(tmp_path), scenes=48, epochs=1, batch_size=16, hidden_dim=16,
                                        progress=False))
    printed = capsys.readouterr().out
    assert "| GATraj+PnS |" in printed and "improvement" in printed and str(tmp_path) in printed
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved["metrics"]) == {"GATraj", "GATraj+PnS"}
    assert {"minFDE_20", "minFDE_1", "minADE_20", "minADE_1"} <= set(saved["improvement_percent"])
    for name in ("scene_predictions.png", "predecessor_heatmap.png", "training_curves.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    for run in ("GATraj", "GATraj_PnS"):
        assert (tmp_path / run / "last.pt").exists() and (tmp_path / run / "metrics.csv").exists()
    assert torch.isfinite(torch.tensor(summary["metrics"]["GATraj+PnS"]["minFDE_20"]))
