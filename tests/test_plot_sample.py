"""``pns plot-sample`` / ``viz.plot_sample``: one sample drawn to a PNG, with a checkpoint's modes and
PnS predecessors, and bad input as one ``pns: error:`` line."""

from __future__ import annotations

import os

import pytest

from pns_plugin.apps import viz
from pns_plugin.apps.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DATA_ROOT = os.environ.get("PNS_DATA_ROOT")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py
SMALL_WORLD = ["--world-scenes", "20"]


def _is_png(path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(8) == PNG_MAGIC and os.path.getsize(path) > 5000


@pytest.fixture
def legends(monkeypatch):
    """Every legend label of every figure saved during the test (captured before the figure closes)."""
    seen: list[list[str]] = []
    original = viz.save_figure

    def spy(fig, path, dpi=120):
        seen.append([label for ax in fig.axes for label in ax.get_legend_handles_labels()[1]])
        return original(fig, path, dpi)

    monkeypatch.setattr(viz, "save_figure", spy)
    return seen


@pytest.mark.parametrize("dataset", ["world", "world_targets"])
def test_cli_writes_png_for_generated_data(tmp_path, capsys, dataset):
    out = tmp_path / f"{dataset}.png"
    assert main(["plot-sample", "--dataset", dataset, *SMALL_WORLD, "--index", "1", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert _is_png(out)
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]  # written atomically


@needs_data
@pytest.mark.parametrize("dataset", ["av2_sensor", "nuscenes_scenarionet"])
def test_cli_writes_png_with_lanes_for_real_data(tmp_path, capsys, legends, dataset):
    out = tmp_path / f"{dataset}.png"
    assert main(["plot-sample", "--dataset", dataset, "--data-root", DATA_ROOT, "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert _is_png(out)
    (labels,) = legends
    assert any(label.startswith("HD-map lane centre lines") for label in labels), labels
    assert "target (history)" in labels and "target (future)" in labels


@needs_data
def test_navmap_is_labelled_road_centre_lines(tmp_path, legends):
    fig = viz.plot_sample("argoverse1", tmp_path / "a1.png", map="osm_navmap", limit=5,
                                    data_root=DATA_ROOT)
    assert fig.num_lanes > 0 and fig.frame == "target frame, +y = heading"
    assert any("road centre lines (not lanes)" in label for label in legends[0]), legends[0]


def _tiny_checkpoint(path, backbone: str):
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.registry import backbone_horizon
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.checkpoint import save_checkpoint
    from pns_plugin.engine.models import ModelSpec, build_model

    data = DataSpec("world_targets" if backbone == "laformer" else "world", world={"num_scenes": 20})
    obs_len, pred_len = backbone_horizon(data)
    modes = 5 if backbone == "laformer" else 6
    spec = ModelSpec(backbone, {"hidden_dim": 16, "num_modes": modes, "obs_len": obs_len, "pred_len": pred_len},
                     PnSConfig().to_dict())
    model = build_model(spec)
    save_checkpoint(path, {"model": model.state_dict(), "model_spec": spec.to_dict(), "data_spec": data.to_dict()})
    return modes


@pytest.mark.parametrize("backbone", ["laformer", "gatraj"])
def test_checkpoint_adds_modes_and_predecessors(tmp_path, capsys, legends, backbone):
    ckpt = tmp_path / "last.pt"
    modes = _tiny_checkpoint(ckpt, backbone)
    out = tmp_path / "pred.png"
    # no --dataset: the data spec is the checkpoint's
    assert main(["plot-sample", "--checkpoint", str(ckpt), "--index", "2", "--step", "6", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert _is_png(out)
    (labels,) = legends
    assert f"{modes} predicted modes (colour, label = probability)" in labels
    assert "top-2 predecessors (PnS)" in labels
    fig = viz.plot_sample(checkpoint=ckpt, path=tmp_path / "api.png", index=2, step=5)
    assert len(fig.mode_probs) == modes and abs(sum(fig.mode_probs) - 1.0) < 1e-4
    assert fig.predecessors and fig.step == 5 and fig.model.endswith("+PnS")
    assert all(0 <= row and 0.0 <= p <= 1.0 for row, p in fig.predecessors)


def test_viz_api_entry(tmp_path):
    fig = viz.plot_sample("world", tmp_path / "w.png", world={"num_scenes": 20}, index=0)
    assert _is_png(fig.path) and fig.kind == "scene" and fig.frame.startswith("dataset frame")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--dataset", "world", *SMALL_WORLD, "--index", "100000"], "valid indices 0..3"),
        (["--dataset", "world", *SMALL_WORLD, "--index", "-1"], "valid indices 0..3"),
        (["--dataset", "world", *SMALL_WORLD, "--step", "13"], "valid 1..12"),
        ([], "needs --dataset or --checkpoint"),
    ],
)
def test_bad_input_is_one_error_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "x.png"
    assert main(["plot-sample", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pns: error:") and needle in err[0], err
    assert not out.exists()


def test_checkpoint_on_the_wrong_kind_of_data(tmp_path, capsys):
    ckpt = tmp_path / "last.pt"
    _tiny_checkpoint(ckpt, "laformer")
    assert main(["plot-sample", "--checkpoint", str(ckpt), "--dataset", "world", *SMALL_WORLD,
                 "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pns: error:") and "vehicle data" in err and "\n" not in err
