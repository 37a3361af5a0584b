"""PnS on LAformer through the real entry point: the four configurations, gradients, detach, edge cases, training."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from conftest import require_dataset
from pns_adapters.laformer import LAformerAdapter, is_laformer, parameter_counts
from pns_backbones.laformer import LAformer, count_parameters

import pns_plugin

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_laformer import (  # noqa: E402  (the synthetic-batch helpers)
    OUTPUT_KEYS,
    T_F,
    assert_outputs_close,
    collate,
    make_batch,
    make_samples,
    small_model,
)


def attached(use_map=False, seed=0, **kwargs):
    model = small_model(use_map, seed=seed, **kwargs)
    return pns_plugin.attach(model)  # found through the `pns_plugin` entry point `laformer`


def test_entry_point_registers_the_adapter():
    names = [info.name for info in pns_plugin.list_adapters()]
    assert "laformer" in names
    adapter = pns_plugin.find_adapter(small_model())
    assert isinstance(adapter, LAformerAdapter)
    assert isinstance(pns_plugin.find_adapter(None, "laformer"), LAformerAdapter)
    assert is_laformer(small_model()) and not is_laformer(torch.nn.Linear(2, 2))

    class LAformer(torch.nn.Module):  # same name, foreign module: not claimed
        pass

    assert not is_laformer(LAformer())


@pytest.mark.parametrize("use_map", [False, True], ids=["LAformer+PnS", "LAformer+HD+PnS"])
def test_attached_shapes_loss_and_gradients(use_map):
    model = attached(use_map)
    assert isinstance(model.pns, pns_plugin.PnSModule)
    batch = make_batch(num_lanes=(5, 2, 3) if use_map else None)
    out = model(batch)
    b = batch.batch_size
    assert out["loc"].shape == (b, 5, T_F, 2) and out["pi"].shape == (b, 5)
    trace = pns_plugin.pns_output(model)
    assert torch.allclose(out["pns_loss"], trace.loss)
    lam = model.pns.config.loss_weight
    expected = out["reg"] + out["cls"] + lam * out["pns_loss"] + (out["lane_loss"] if use_map else 0)
    assert torch.allclose(out["loss"], expected)
    assert all(torch.isfinite(out[k]).all() for k in OUTPUT_KEYS)
    # candidates: the other valid agents of the same sample, never the target itself or padding
    edges = trace.edges
    a = batch.agents.shape[1]
    assert edges.degree().tolist() == [3, 0, 5]
    assert not bool((edges.candidate_index % a == 0).any())
    assert torch.equal(edges.candidate_index // a, edges.successor_index)
    assert trace.labels.shape == (b, T_F) and (trace.labels[1] == -1).all()
    out["loss"].backward()
    for name, p in model.pns.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("use_map", [False, True])
def test_detach_restores_exact_outputs(use_map):
    model = small_model(use_map).eval()
    batch = make_batch(num_lanes=(5, 2, 3) if use_map else None)
    with torch.no_grad():
        before = model(batch)
        pns_plugin.attach(model)
        with_pns = model(batch)
        pns_plugin.detach(model)
        after = model(batch)
    assert not torch.allclose(before["loc"], with_pns["loc"])  # PnS changes the decoder input
    assert "pns_loss" not in after and not hasattr(model, "pns")
    for key in ("loc", "scale", "pi", "loss"):
        assert torch.equal(before[key], after[key]), key


def test_zero_neighbours_is_finite():
    model = attached()
    for batch in (make_batch((1,)), make_batch((1, 1)), make_batch((1, 4))):
        out = model(batch)
        assert all(torch.isfinite(out[k]).all() for k in OUTPUT_KEYS)
        assert torch.isfinite(out["pns_loss"])
        out["loss"].backward()
        assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
        model.zero_grad()
    trace = pns_plugin.pns_output(model)
    assert (trace.labels[0] == -1).all() and (trace.top_edges[0] == -1).all()


def test_distance_filter_uses_the_last_observed_position():
    batch = make_batch((5,), seed=0)
    batch.agent_mask[0, 4, -2:] = False  # neighbour 4 is far away and not observed "now"
    batch.agents[0, 4, -2:] = 0.0
    batch.agents[0, 4, :-2] += 500.0
    model = pns_plugin.attach(small_model(), pns_plugin.PnSConfig.paper_thresholds())
    out = model(batch)
    assert torch.isfinite(out["loss"])
    kept = pns_plugin.pns_output(model).edges.candidate_index.tolist()
    assert 4 not in kept and kept  # without filling, its padding (0, 0) would pass the 20 m test


def test_padding_does_not_change_outputs_with_pns():
    model = attached(use_map=True).eval()
    samples = make_samples((4, 1, 6), (7, 2, 3), seed=1)
    with torch.no_grad():
        tight = model(collate(samples))
        padded = model(collate(samples, a_max=9, m_max=11, junk=True))
    assert_outputs_close(tight, padded, keys=(*OUTPUT_KEYS, "pns_loss"))


@pytest.mark.parametrize("use_map", [False, True], ids=["LAformer+PnS", "LAformer+HD"])
def test_training_on_a_fixed_batch_lowers_the_loss(use_map):
    model = attached(use_map, seed=1) if not use_map else small_model(True, seed=1)
    batch = make_batch((4, 3, 6, 2), num_lanes=(5, 3, 4, 6) if use_map else None, seed=7)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def eval_loss():
        model.eval()
        with torch.no_grad():
            loss = float(model(batch)["loss"])
        model.train()
        return loss

    start = eval_loss()
    for _ in range(40):
        opt.zero_grad()
        model(batch)["loss"].backward()
        opt.step()
    end = eval_loss()
    assert end < 0.7 * start, (start, end)


def test_parameter_counts_of_the_four_configurations():
    counts = parameter_counts()
    totals = {name: c["total"] for name, c in counts.items()}
    assert totals == {"LAformer": 139_845, "LAformer+PnS": 213_201, "LAformer+HD": 403_089,
                      "LAformer+HD+PnS": 476_445}
    # 68,428 for the paper's formulation + 4,928 for the relative-trace encoder (PnSConfig.relative_trace)
    assert counts["LAformer+PnS"]["pns"] == counts["LAformer+HD+PnS"]["pns"] == 73_356
    model = pns_plugin.attach(LAformer(obs_len=5, pred_len=12, refinement=True))
    assert count_parameters(model)["total"] == 263_763


# ---------------------------------------------------------------------------------------------
# Real data: a couple of Argoverse 1 sequences (2 s observed, 3 s future at 10 Hz)
# ---------------------------------------------------------------------------------------------


def _av1_files(n):
    """The first ``n`` Argoverse 1 CSVs: skip only without a data root (tests/conftest.py); a missing folder or a
    loader error fails the test."""
    from pns_plugin.data.vehicle.argoverse1 import DATASET_DIR, argoverse1_dir

    folder = argoverse1_dir(require_dataset(DATASET_DIR).parent)
    files = sorted(Path(folder).glob("*.csv"), key=lambda p: (len(p.stem), p.stem))[:n]
    assert len(files) == n, f"{folder} holds {len(files)} CSVs, expected at least {n}"
    return files


def test_real_argoverse1_samples_map_free_with_pns():
    from pns_plugin.data.vehicle.argoverse1 import load_argoverse1_file
    from pns_plugin.data.vehicle.dataset import collate_vehicle

    samples = [load_argoverse1_file(path, rate_hz=10) for path in _av1_files(3)]
    batch = collate_vehicle(samples)
    assert batch.agents.shape[2] == 20 and batch.future.shape[1] == 30
    torch.manual_seed(0)
    model = pns_plugin.attach(LAformer(obs_len=20, pred_len=30))
    out = model(batch)
    assert out["loc"].shape == (3, 5, 30, 2)
    assert all(torch.isfinite(out[k]).all() for k in (*OUTPUT_KEYS, "pns_loss"))
    trace = pns_plugin.pns_output(model)
    assert trace.labelled > 0  # real neighbours give real predecessor labels
    out["loss"].backward()
    assert all(p.grad is not None for p in model.pns.parameters())
    # eval on the real batch: padding-independent (each sample alone gives the same prediction)
    model.eval()
    with torch.no_grad():
        together = model(batch)
        alone = model(collate_vehicle(samples[:1]))
    assert torch.allclose(together["loc"][0], alone["loc"][0], atol=1e-4)
    # its wall time: benchmarks/pipeline_timings, case laformer_pns_av1_3_samples
