"""Tests of pns_plugin.apps.viz: figures come out as non-empty PNGs, atomically, for small inputs."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from pns_plugin.apps import viz

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(8)
    return head == PNG_MAGIC and os.path.getsize(path) > 1000


def _scene(n=4, t_h=8, t_f=12, seed=0):
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, 10, size=(n, 1, 2))
    vel = rng.normal(0, 0.4, size=(n, 1, 2))
    obs = start + vel * np.arange(t_h)[None, :, None]
    fut = obs[:, -1:] + vel * np.arange(1, t_f + 1)[None, :, None]
    return obs, fut


def test_import_has_no_matplotlib_side_effect():
    code = "import sys, pns_plugin.apps.viz; assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_plot_scene_full(tmp_path):
    obs, fut = _scene()
    modes = torch.from_numpy(fut[0][None] + np.random.default_rng(1).normal(0, 0.3, (20, 12, 2)))
    probs = torch.softmax(torch.randn(20), 0)
    fig, ax = viz.new_figure()
    viz.plot_scene(
        ax,
        torch.from_numpy(obs),
        torch.from_numpy(fut),
        successor=0,
        modes=modes,
        mode_probs=probs,
        predecessors=[(2, 0.7), (3, 0.2)],
        title="full",
    )
    labels = ax.get_legend_handles_labels()[1]
    assert "successor (observed)" in labels and "predecessor (observed)" in labels
    out = viz.save_figure(fig, tmp_path / "deep" / "dir" / "scene.png")
    assert _is_png(out)
    assert not [p for p in os.listdir(tmp_path / "deep" / "dir") if p.startswith(".tmp")]


def test_plot_scene_minimal_inputs(tmp_path):
    obs, _ = _scene(n=1)
    fig, ax = viz.new_figure()
    viz.plot_scene(ax, obs, None, successor=0, modes=None, mode_probs=None, predecessors=None)
    assert _is_png(viz.save_figure(fig, tmp_path / "single.png"))
    fig, ax = viz.new_figure()
    viz.plot_scene(ax, obs, None, successor=0, modes=np.zeros((0, 12, 2)), predecessors=[])
    assert _is_png(viz.save_figure(fig, tmp_path / "empty_modes.png"))
    with pytest.raises(ValueError, match="mode_probs"):
        fig, ax = viz.new_figure()
        try:
            viz.plot_scene(ax, obs, None, modes=np.zeros((3, 12, 2)), mode_probs=np.ones(2))
        finally:
            viz.save_figure(fig, tmp_path / "bad.png")


def test_heatmap_with_and_without_candidates(tmp_path):
    probs = torch.softmax(torch.randn(4, 12), 0)
    true = np.array([0, 0, 1, 1, 1, 2, 2, -1, 3, 3, 3, 3])
    fig, ax = viz.new_figure()
    viz.plot_predecessor_heatmap(ax, probs, ["a", "b", "c", "d"], true, title="probs")
    assert _is_png(viz.save_figure(fig, tmp_path / "heat.png"))
    fig, ax = viz.new_figure()
    viz.plot_predecessor_heatmap(ax, np.zeros((0, 12)), [], None)
    assert _is_png(viz.save_figure(fig, tmp_path / "heat_empty.png"))
    with pytest.raises(ValueError, match="labels"):
        viz.plot_predecessor_heatmap(ax, probs, ["a"], None)


def test_training_curves(tmp_path):
    hist = {
        "baseline": [{"epoch": e, "loss": 3.0 / (e + 1), "minFDE": 1.0} for e in range(5)],
        "pns": [{"epoch": e, "loss": 2.0 / (e + 1)} for e in range(5)] + [{"epoch": 5, "loss": float("nan")}],
    }
    fig, (a, b) = viz.new_figure(ncols=2)
    viz.plot_training_curves(a, hist, key="loss")
    viz.plot_training_curves(b, {"empty": []}, key="minFDE")
    assert len(a.get_lines()) == 2
    assert _is_png(viz.save_figure(fig, tmp_path / "curves.png"))


def test_save_figure_closes_and_replaces(tmp_path):
    import matplotlib.pyplot as plt

    path = tmp_path / "f.png"
    path.write_bytes(b"old")
    fig, ax = viz.new_figure()
    ax.plot([0, 1], [0, 1])
    before = set(plt.get_fignums())
    viz.save_figure(fig, path)
    assert fig.number not in plt.get_fignums() and set(plt.get_fignums()) <= before
    assert _is_png(path)


def test_plot_world_scene(tmp_path):
    from pns_plugin.data.world.config import WorldConfig
    from pns_plugin.data.world.generator import generate_world

    world = generate_world(WorldConfig(num_scenes=3, seed=2))
    for i in range(world.num_scenes):
        assert _is_png(viz.plot_world_scene(world, i, tmp_path / f"world{i}.png"))
    # a plain WindowSet (no ground truth) and explicit modes work too
    plain = world.to_window_set()
    modes = world.window(0)[0, 8:][None].repeat(3, 0)
    out = viz.plot_world_scene(
        plain, 0, tmp_path / "plain.png", successor=0, modes=modes, mode_probs=[0.5, 0.3, 0.2]
    )
    assert _is_png(out)
