"""Trivial baselines: constant velocity and the greedy multi-modal fit against hand-worked answers, via evaluate()."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from pns_plugin.core.errors import InputError, InputTypeError, PnSError
from pns_plugin.data.types import SceneBatch, VehicleBatch
from pns_plugin.engine.baselines import (
    ConstantVelocityModes,
    constant_velocity,
    default_grid,
    fit_multimodal_cv,
    greedy_select,
    last_velocity,
    stationary,
)
from pns_plugin.engine.evaluation import evaluate


def scene(tracks, obs_len=2, scene_index=None):
    """A SceneBatch from absolute tracks ``[N, T, 2]`` (one scene unless ``scene_index``)."""
    positions = torch.tensor(tracks, dtype=torch.float32)
    batch = torch.zeros(len(tracks), dtype=torch.long) if scene_index is None else torch.tensor(scene_index)
    return SceneBatch(positions, batch, int(batch.max()) + 1, obs_len=obs_len)


def test_constant_velocity_is_exact_on_a_straight_line_at_constant_speed():
    # two walkers, 1.5 m/step along x and 0.5 m/step along -y, from arbitrary places
    a = [[10 + 1.5 * t, 3.0] for t in range(6)]
    b = [[-2.0, 7 - 0.5 * t] for t in range(6)]
    metrics = evaluate(constant_velocity(), [scene([a, b], obs_len=3)], ks=(1,))
    assert metrics["minADE_1"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["minFDE_1"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["num_agents"] == 2


def test_a_right_angle_turn_hand_worked():
    # moving +x at 1 m/step, then turning to +y: CV says (1+t, 0), the truth is (1, t)
    track = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]
    cv = evaluate(constant_velocity(), [scene([track])], ks=(1,))
    assert cv["minADE_1"] == pytest.approx((math.sqrt(2) + 2 * math.sqrt(2)) / 2, rel=1e-6)
    assert cv["minFDE_1"] == pytest.approx(2 * math.sqrt(2), rel=1e-6)
    still = evaluate(stationary(), [scene([track])], ks=(1,))
    assert still["minFDE_1"] == pytest.approx(2.0, rel=1e-6)
    # a mode turned +90 degrees (counter-clockwise) is exact; best-of-2 finds it whatever its rank
    two = ConstantVelocityModes([[1.0, 0.0], [1.0, math.pi / 2]], "two")
    m = evaluate(two, [scene([track])], ks=(2, 1))
    assert m["minADE_2"] == pytest.approx(0.0, abs=1e-6) and m["minFDE_2"] == pytest.approx(0.0, abs=1e-6)
    assert m["minFDE_1"] == pytest.approx(2 * math.sqrt(2), rel=1e-6)  # K = 1: the first (most probable) mode


def test_missing_history_steps_are_bridged_and_a_lone_step_stays_put():
    history = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [9.0, 9.0], [3.0, 0.0], [8.0, 8.0]],
                            [[5.0, 5.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, False, True, False], [True, False, False, False, False]])
    anchor, velocity, lag = last_velocity(history, mask)
    # row 0: j1 = 3, j0 = 1 -> v = (3 - 1) / 2 = 1 m/step along x, one step behind "now"
    assert anchor[0].tolist() == [3.0, 0.0] and velocity[0].tolist() == [1.0, 0.0] and lag[0] == 1
    # row 1: one valid step -> no velocity
    assert anchor[1].tolist() == [5.0, 5.0] and velocity[1].tolist() == [0.0, 0.0] and lag[1] == 4


def vehicle_batch(history, mask, future, future_mask):
    b = len(history)
    agents = torch.tensor(history, dtype=torch.float32)[:, None]
    return VehicleBatch(agents=agents, agent_mask=torch.tensor(mask)[:, None], agent_type=torch.zeros(b, 1).long(),
                        future=torch.tensor(future, dtype=torch.float32), future_mask=torch.tensor(future_mask),
                        origin=torch.zeros(b, 2), rotation=torch.zeros(b))


def test_vehicle_batches_use_the_target_row_its_masks_and_the_frame_as_given():
    # last observed step missing: v = 2 m/step along +y from step 1, so "now" is at y = 4 and the
    # future at 6, 8, 10; the third future step is unknown and not scored
    batch = vehicle_batch([[[0, 0], [0, 2], [0, 0]]], [[True, True, False]],
                          [[[0, 6], [0, 8], [0, 99]]], [[True, True, False]])
    out = constant_velocity()(batch)
    assert out["loc"].shape == (1, 1, 3, 2) and out["scene"] is None
    assert out["loc"][0, 0, :, 1].tolist() == [6.0, 8.0, 10.0]
    m = evaluate(constant_velocity(), [batch], ks=(1,))
    assert m["minADE_1"] == pytest.approx(0.0, abs=1e-6) and m["minFDE_1"] == pytest.approx(0.0, abs=1e-6)


def test_greedy_fit_picks_the_hand_computable_pairs_in_order():
    # all walkers observed at (0, 0), (1, 0): two continue at 1 m/step, one at 0.5 m/step
    fast = [[0, 0], [1, 0], [2, 0], [3, 0]]
    slow = [[0, 0], [1, 0], [1.5, 0], [2, 0]]
    grid = torch.tensor([[0.5, 0.0], [1.0, 0.0], [2.0, 0.0]], dtype=torch.float64)
    # K = 1: s = 1 costs (0.75 + 1) / 3 (the slow walker), s = 0.5 costs 2 (0.75 + 1) / 3, s = 2 more
    one = fit_multimodal_cv([scene([fast, fast, slow])], 1, grid=grid)
    assert one.pairs.tolist() == [[1.0, 0.0]]
    two = fit_multimodal_cv([scene([fast, fast, slow])], 2, grid=grid)
    assert two.pairs.tolist() == [[1.0, 0.0], [0.5, 0.0]]  # prefix-consistent: the K = 1 pick first
    assert two.num_fit_targets == 3
    assert evaluate(two, [scene([fast, fast, slow])], ks=(2,))["minFDE_2"] == pytest.approx(0.0, abs=1e-6)


def test_greedy_select_rules_against_brute_force():
    rng = np.random.default_rng(0)
    ade, fde = rng.random((12, 6)), rng.random((12, 6))
    scene_index = np.repeat(np.arange(4), 3)
    for rule in ("per_agent", "per_agent_fde", "per_scene"):
        first = greedy_select(ade, fde, 1, rule, scene_index)
        if rule == "per_scene":
            best = int(np.argmin(ade.sum(0) + fde.sum(0)))
        else:
            best = int(np.argmin(ade.mean(0) + fde.mean(0)))
        assert first == [best]
        chosen = greedy_select(ade, fde, 6, rule, scene_index)
        assert sorted(chosen) == list(range(6))
    # second pick, per_agent, brute force over the remaining candidates
    first = greedy_select(ade, fde, 1)[0]
    scores = [np.minimum(ade[:, first], ade[:, c]).mean() + np.minimum(fde[:, first], fde[:, c]).mean()
              if c != first else np.inf for c in range(6)]
    assert greedy_select(ade, fde, 2)[1] == int(np.argmin(scores))


def test_grid_and_bad_input():
    grid = default_grid()
    assert grid.shape == (741, 2) and grid[0].tolist() == [0.0, 0.0]
    assert float(grid[:, 0].max()) == pytest.approx(2.0) and math.degrees(float(grid[:, 1].max())) == pytest.approx(90)
    with pytest.raises(InputError, match="speed factors"):
        ConstantVelocityModes([[-1.0, 0.0]], "bad")
    with pytest.raises(InputError, match=r"\[M >= 1, 2\]"):
        ConstantVelocityModes([[1.0, 0.0, 3.0]], "bad")
    with pytest.raises(InputTypeError, match="SceneBatch or a VehicleBatch"):
        constant_velocity()({"positions": 1})
    with pytest.raises(InputError, match="k must be in 1..2"):
        greedy_select(np.ones((3, 2)), np.ones((3, 2)), 3)
    with pytest.raises(InputError, match="per_scene"):
        greedy_select(np.ones((3, 2)), np.ones((3, 2)), 1, "per_scene")
    with pytest.raises(InputError, match="no batch"):
        fit_multimodal_cv([], 1)


def test_pns_baselines_command_on_a_tiny_world(capsys, tmp_path):
    from pns_plugin.apps.cli import main

    out = tmp_path / "b.json"
    assert main(["baselines", "--dataset", "world", "--world-scenes", "12", "--k", "5", "1", "--no-progress",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in ("stationary", "constant velocity", "multi-modal CV (fitted on train)"):
        assert name in text
    payload = json.loads(out.read_text())
    assert set(payload) == {"metrics", "modes", "best", "protocol_card"}
    assert payload["protocol_card"]["split"] == "test" and payload["protocol_card"]["ks"] == [5, 1]
    assert len(payload["modes"]["multi-modal CV (fitted on train)"]) == 5
    mm = payload["metrics"]["multi-modal CV (fitted on train)"]
    assert mm["minADE_5"] <= mm["minADE_1"]
    assert payload["best"]["minADE_5"]["value"] == min(m["minADE_5"] for m in payload["metrics"].values())


def test_pns_baselines_bad_input_names_the_flag(capsys):
    from pns_plugin.apps.cli import main

    assert main(["baselines", "--dataset", "world", "--world-scenes", "4", "--k", "0"]) == 2
    assert "--k" in capsys.readouterr().err
    assert main(["baselines", "--dataset", "world", "--world-scenes", "4", "--split", "train"]) == 2
    assert "fitted on 'train'" in capsys.readouterr().err
    assert issubclass(InputError, PnSError)


@pytest.mark.usefixtures("data_root")  # skip only without a data root (tests/conftest.py)
def test_pns_baselines_command_on_a_small_real_subset(capsys):
    from pns_plugin.apps.cli import main

    assert main(["baselines", "--dataset", "argoverse1", "--rate-hz", "2", "--limit", "40", "--k", "5", "1",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "argoverse1 test" in text and text.count("minADE_5=") == 3
