"""Best-of-K metrics against hand-worked numbers and brute-force loops; accumulator sums."""

import math

import pytest
import torch

from pns_plugin.engine.metrics import MetricAccumulator, displacement_errors, top_k_modes


def test_per_agent_independent_minima_hand_worked():
    target = torch.zeros(1, 2, 2)
    modes = torch.zeros(1, 2, 2, 2)
    modes[0, 0] = torch.tensor([[0.0, 0.0], [3.0, 0.0]])  # ADE 1.5, FDE 3
    modes[0, 1] = torch.tensor([[2.0, 0.0], [2.0, 0.0]])  # ADE 2.0, FDE 2
    e = displacement_errors(modes, target, rule="per_agent")
    assert e["ade"].item() == pytest.approx(1.5) and e["fde"].item() == pytest.approx(2.0)
    e = displacement_errors(modes, target, rule="per_agent_fde")
    assert e["ade"].item() == pytest.approx(2.0) and e["fde"].item() == pytest.approx(2.0)
    assert e["miss_fde"].item() == 0.0 and e["miss_max"].item() == 1.0  # max error 2 ≥ 2 m


def test_per_scene_brute_force():
    g = torch.Generator().manual_seed(0)
    modes, target = torch.randn(5, 4, 3, 2, generator=g), torch.randn(5, 3, 2, generator=g)
    scene = torch.tensor([0, 0, 1, 1, 1])
    e = displacement_errors(modes, target, rule="per_scene", scene=scene)
    for s in (0, 1):
        members = (scene == s).nonzero().flatten().tolist()
        best = min(range(4), key=lambda m: sum(float((modes[i, m] - target[i]).norm(dim=-1).mean()) for i in members))
        for i in members:
            assert e["ade"][i].item() == pytest.approx(float((modes[i, best] - target[i]).norm(dim=-1).mean()))


def test_masked_final_step_is_last_valid():
    target = torch.zeros(1, 3, 2)
    modes = torch.tensor([[[[0.0, 0.0], [1.0, 0.0], [9.0, 0.0]]]])
    mask = torch.tensor([[True, True, False]])
    e = displacement_errors(modes, target, mask)
    assert e["fde"].item() == pytest.approx(1.0) and e["ade"].item() == pytest.approx(0.5)


def test_top_k_modes_by_probability():
    modes = torch.arange(4.0).view(1, 4, 1, 1).expand(1, 4, 1, 2)
    probs = torch.tensor([[0.1, 0.4, 0.2, 0.3]])
    sel, p = top_k_modes(modes, probs, 2)
    assert sel[0, :, 0, 0].tolist() == [1.0, 3.0] and p[0].tolist() == pytest.approx([0.4, 0.3])


def test_accumulator_is_sum_over_count_not_mean_of_means():
    acc = MetricAccumulator()
    acc.update("ade", torch.tensor([1.0, 1.0, 1.0]))
    acc.update("ade", torch.tensor([4.0]))
    assert acc.compute()["ade"] == pytest.approx(7 / 4)
    assert math.isnan(MetricAccumulator(sums={"x": 0.0}, counts={"x": 0}).compute()["x"])


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"modes must be \[N, K, T, 2\]"):
        displacement_errors(torch.zeros(2, 3, 2), torch.zeros(2, 3, 2))
