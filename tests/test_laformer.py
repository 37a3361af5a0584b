"""LAformer backbone: shapes, finite losses, masking of padded agents / steps / lanes, determinism, counts."""

from __future__ import annotations

import math

import pytest
import torch
from pns_backbones.laformer import LAformer, count_parameters
from pns_backbones.laformer.encoder import AGENT_FEATURES, agent_features, masked_gru
from pns_backbones.laformer.lane_aware import lane_labels, lane_nll

from pns_plugin.data.types import VehicleBatch

T_H, T_F = 5, 12  # nuScenes horizons (2 Hz)


# ---------------------------------------------------------------------------------------------
# Synthetic batches (also used by test_laformer_adapter.py)
# ---------------------------------------------------------------------------------------------


def make_samples(num_agents, num_lanes=None, t_h=T_H, t_f=T_F, p=5, seed=0, missing=True):
    """Per-sample dicts of plausible target-centric scenes (target drives along +y)."""
    g = torch.Generator().manual_seed(seed)
    samples = []
    for i, n in enumerate(num_agents):
        speed = 2.0 + 3.0 * torch.rand((), generator=g)
        steps = torch.arange(-(t_h - 1), t_f + 1, dtype=torch.float32)
        curve = 0.3 * torch.randn((), generator=g)
        target = torch.stack([curve * (steps.clamp(min=0) ** 2) / 10, speed * steps], dim=-1)
        agents = [target[:t_h]]
        for _ in range(n - 1):
            start = torch.tensor([10.0, 30.0]) * (torch.rand(2, generator=g) * 2 - 1) + torch.tensor([0.0, 15.0])
            vel = torch.randn(2, generator=g)
            agents.append(start + vel * steps[:t_h, None])
        agents = torch.stack(agents)  # [n, T_h, 2]
        mask = torch.ones(n, t_h, dtype=torch.bool)
        if missing and n > 2:
            mask[2, : t_h // 2] = False  # a neighbour that appears late
        if missing and n > 3:
            mask[3, 1] = False  # a gap in the middle
        types = torch.randint(0, 4, (n,), generator=g)
        types[0] = 0
        sample = {"agents": agents, "agent_mask": mask, "agent_type": types, "future": target[t_h:],
                  "future_mask": torch.ones(t_f, dtype=torch.bool)}
        if num_lanes is not None:
            m = num_lanes[i]
            lanes, lmask = [], []
            for j in range(m):
                x0 = 3.5 * (j % 3 - 1) + 0.2 * torch.randn((), generator=g)
                y0 = -10.0 + 12.0 * (j // 3)
                pts = torch.stack([torch.full((p,), float(x0)), y0 + 3.0 * torch.arange(p, dtype=torch.float32)], -1)
                lanes.append(pts)
                lm = torch.ones(p, dtype=torch.bool)
                if j == 1:
                    lm[-2:] = False  # a short segment
                lmask.append(lm)
            sample["lanes"] = torch.stack(lanes) if m else torch.zeros(0, p, 2)
            sample["lane_mask"] = torch.stack(lmask) if m else torch.zeros(0, p, dtype=torch.bool)
            sample["lane_attrs"] = torch.randint(-1, 2, (m, 3), generator=g).float()
        samples.append(sample)
    return samples


def collate(samples, a_max=None, m_max=None, junk=False, seed=123):
    """Pad samples into a :class:`VehicleBatch`; with ``junk`` every masked slot holds random values."""
    g = torch.Generator().manual_seed(seed)
    b = len(samples)
    t_h = samples[0]["agents"].shape[1]
    a_max = a_max or max(s["agents"].shape[0] for s in samples)

    def filler(*shape):
        return 50 * torch.randn(*shape, generator=g) if junk else torch.zeros(*shape)

    agents = filler(b, a_max, t_h, 2)
    agent_mask = torch.zeros(b, a_max, t_h, dtype=torch.bool)
    agent_type = torch.full((b, a_max), 3, dtype=torch.long)
    for i, s in enumerate(samples):
        n = s["agents"].shape[0]
        agents[i, :n] = torch.where(s["agent_mask"][..., None], s["agents"], agents[i, :n])
        agent_mask[i, :n] = s["agent_mask"]
        agent_type[i, :n] = s["agent_type"]
    kwargs = {}
    if "lanes" in samples[0]:
        p = samples[0]["lanes"].shape[1]
        m_max = m_max if m_max is not None else max(s["lanes"].shape[0] for s in samples)
        lanes = filler(b, m_max, p, 2)
        lane_mask = torch.zeros(b, m_max, p, dtype=torch.bool)
        lane_attrs = filler(b, m_max, 3)
        for i, s in enumerate(samples):
            m = s["lanes"].shape[0]
            lanes[i, :m] = torch.where(s["lane_mask"][..., None], s["lanes"], lanes[i, :m])
            lane_mask[i, :m] = s["lane_mask"]
            lane_attrs[i, :m] = s["lane_attrs"]
        kwargs = {"lanes": lanes, "lane_mask": lane_mask, "lane_attrs": lane_attrs}
    return VehicleBatch(
        agents=agents, agent_mask=agent_mask, agent_type=agent_type,
        future=torch.stack([s["future"] for s in samples]),
        future_mask=torch.stack([s["future_mask"] for s in samples]),
        origin=torch.zeros(b, 2), rotation=torch.zeros(b), sample_ids=[str(i) for i in range(b)], dt=0.5, **kwargs,
    )


def make_batch(num_agents=(4, 1, 6), num_lanes=None, seed=0, **kwargs):
    return collate(make_samples(num_agents, num_lanes, seed=seed), **kwargs)


def small_model(use_map=False, refinement=False, seed=0, **kwargs):
    torch.manual_seed(seed)
    return LAformer(obs_len=T_H, pred_len=T_F, use_map=use_map, refinement=refinement, **kwargs)


OUTPUT_KEYS = ("loc", "scale", "pi", "loss", "reg", "cls")


def assert_outputs_close(a, b, rows=None, atol=1e-5, keys=OUTPUT_KEYS):
    for key in keys:
        x, y = a[key], b[key]
        if rows is not None and x.dim() > 0:
            x, y = x[rows], y[rows]
        assert torch.allclose(x, y, atol=atol, rtol=1e-5), (key, (x - y).abs().max())


# ---------------------------------------------------------------------------------------------
# Shapes and losses
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("use_map", [False, True])
@pytest.mark.parametrize("refinement", [False, True])
def test_shapes_and_finite_losses(use_map, refinement):
    model = small_model(use_map, refinement)
    batch = make_batch(num_lanes=(7, 0, 3) if use_map else None)
    out = model(batch)
    b = batch.batch_size
    assert out["loc"].shape == (b, 5, T_F, 2) and out["scale"].shape == (b, 5, T_F, 2)
    assert out["pi"].shape == (b, 5)
    assert torch.equal(out["target"], batch.future) and torch.equal(out["target_mask"], batch.future_mask)
    assert torch.equal(out["scene"], torch.arange(b))
    assert (out["scale"] > 0).all()
    expected = out["reg"] + out["cls"]
    if use_map:
        assert out["lane_log_probs"].shape == (b, 7, T_F)
        assert out["lane_labels"].shape == (b, T_F)
        assert torch.isfinite(out["lane_loss"]) and out["lane_loss"] > 0
        expected = expected + out["lane_loss"]
    else:
        assert "lane_loss" not in out
    if refinement:
        assert out["loc_stage_one"].shape == out["loc"].shape
        expected = expected + out["refine_loss"] + out["heading_loss"]
    assert torch.allclose(out["loss"], expected)
    for key in OUTPUT_KEYS:
        assert torch.isfinite(out[key]).all(), key
    out["loss"].backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_wrong_horizon_and_missing_lanes_are_clear_errors():
    with pytest.raises(ValueError, match="pred_len=30"):
        LAformer()(make_batch())
    with pytest.raises(ValueError, match="needs a batch with lanes"):
        small_model(use_map=True)(make_batch())


def test_agent_feature_layout():
    batch = make_batch((4,), seed=3)
    feats, mask = agent_features(batch)
    assert feats.shape == (1, 4, T_H, AGENT_FEATURES) and AGENT_FEATURES == 10
    x = feats[0, 0]
    assert torch.allclose(x[:, :2], batch.agents[0, 0])
    assert torch.allclose(x[1:, 2:4], batch.agents[0, 0, 1:] - batch.agents[0, 0, :-1])
    assert torch.equal(x[0, 2:4], torch.zeros(2))
    assert torch.allclose(x[:, 4], torch.linspace(-1, 0, T_H))
    assert torch.equal(x[:, 5:9], torch.tensor([1.0, 0, 0, 0]).expand(T_H, 4))  # vehicle one-hot
    assert torch.equal(x[:, 9], torch.ones(T_H)) and torch.equal(feats[0, 1:, :, 9], torch.zeros(3, T_H))
    # agent 3 has a gap at step 1: its step-2 displacement is measured from step 0
    a3 = feats[0, 3]
    assert torch.equal(a3[1], torch.zeros(AGENT_FEATURES))
    assert torch.allclose(a3[2, 2:4], batch.agents[0, 3, 2] - batch.agents[0, 3, 0])


def test_masked_gru_skips_invalid_steps():
    torch.manual_seed(0)
    gru = torch.nn.GRU(3, 4, 2, batch_first=True)
    x = torch.randn(3, 6, 3)
    mask = torch.tensor([[1, 1, 1, 1, 1, 1], [0, 1, 0, 1, 1, 0], [0, 0, 0, 0, 0, 0]], dtype=torch.bool)
    out, last = masked_gru(gru, x, mask)
    for i in range(3):
        steps = mask[i].nonzero().flatten()
        if len(steps) == 0:
            assert torch.equal(last[i], torch.zeros(4)) and torch.equal(out[i], torch.zeros(6, 4))
            continue
        ref_out, ref_h = gru(x[i : i + 1, steps])
        assert torch.allclose(last[i], ref_h[-1, 0], atol=1e-6)
        assert torch.allclose(out[i, steps], ref_out[0], atol=1e-6)
        assert torch.equal(out[i, ~mask[i]], torch.zeros(int((~mask[i]).sum()), 4))


# ---------------------------------------------------------------------------------------------
# Masking: padding never changes a sample's outputs
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("use_map", [False, True])
def test_padding_and_masked_junk_do_not_change_outputs(use_map):
    model = small_model(use_map, refinement=True).eval()
    samples = make_samples((4, 1, 6), (7, 2, 3) if use_map else None, seed=1)
    tight = model(collate(samples))
    padded = model(collate(samples, a_max=9, m_max=12 if use_map else None, junk=True))
    assert_outputs_close(tight, padded)
    if use_map:
        m = tight["lane_log_probs"].shape[1]
        assert torch.allclose(tight["lane_log_probs"], padded["lane_log_probs"][:, :m], atol=1e-5)
        assert torch.isinf(padded["lane_log_probs"][:, m:]).all()
        assert torch.equal(tight["lane_labels"], padded["lane_labels"])


@pytest.mark.parametrize("use_map", [False, True])
def test_outputs_do_not_depend_on_batch_composition(use_map):
    model = small_model(use_map).eval()
    samples = make_samples((3, 6, 2), (2, 8, 5) if use_map else None, seed=2)
    together = model(collate(samples))
    for i, s in enumerate(samples):
        alone = model(collate([s]))
        for key in ("loc", "scale", "pi"):
            assert torch.allclose(together[key][i], alone[key][0], atol=1e-5), key


def test_lane_log_softmax_ignores_padded_lanes():
    model = small_model(use_map=True).eval()
    batch = make_batch((3, 4), num_lanes=(6, 2), seed=4, m_max=9, junk=True)
    out = model(batch)
    lp = out["lane_log_probs"]  # [B, M, T_f]
    valid = torch.tensor([[True] * 6 + [False] * 3, [True] * 2 + [False] * 7])
    assert torch.isinf(lp[~valid]).all() and (lp[~valid] < 0).all()
    assert torch.allclose(lp.exp().sum(dim=1), torch.ones(2, T_F), atol=1e-5)
    # the labels are the brute-force nearest valid vertex, never a padded lane
    labels = out["lane_labels"]
    for b in range(2):
        for t in range(T_F):
            best, arg = math.inf, -1
            for m in range(int(valid[b].sum())):
                pts = batch.lanes[b, m][batch.lane_mask[b, m]]
                d = float((pts - batch.future[b, t]).norm(dim=-1).min())
                if d < best:
                    best, arg = d, m
            assert int(labels[b, t]) == arg
    # the selected top-k lanes are valid lanes
    lane_out = model.lane_aware(torch.randn(2, 9, 64), valid, torch.randn(2, 64), torch.randn(2, 64))
    picked = lane_out.top_lanes
    assert ((picked == -1) | valid.gather(1, picked.clamp(min=0).flatten(1)).view_as(picked)).all()
    assert (picked[1] >= 0).all() and (picked[1] < 2).all()


def test_lane_labels_and_nll_edge_cases():
    lanes = torch.zeros(2, 3, 2, 2)
    lanes[0, 1] = torch.tensor([[0.0, 5.0], [0.0, 6.0]])
    lane_mask = torch.ones(2, 3, 2, dtype=torch.bool)
    lane_valid = torch.tensor([[True, True, False], [False, False, False]])
    future = torch.tensor([[[0.0, 5.5], [0.0, 0.1]], [[1.0, 1.0], [2.0, 2.0]]])
    labels = lane_labels(lanes, lane_mask, lane_valid, future, torch.tensor([[True, True], [True, True]]))
    assert labels.tolist() == [[1, 0], [-1, -1]]
    log_probs = torch.log_softmax(torch.randn(2, 3, 2, requires_grad=True), dim=1)
    loss = lane_nll(log_probs, labels)
    assert torch.allclose(loss, -(log_probs[0, 1, 0] + log_probs[0, 0, 1]))
    assert float(lane_nll(log_probs, torch.full((2, 2), -1)).detach()) == 0.0


def test_sample_without_lanes_and_without_neighbours_is_finite():
    model = small_model(use_map=True, refinement=True)
    batch = make_batch((1, 3), num_lanes=(0, 0))  # no lane anywhere (M = 0)
    out = model(batch)
    assert all(torch.isfinite(out[k]).all() for k in OUTPUT_KEYS)
    assert float(out["lane_loss"]) == 0.0
    batch = make_batch((1, 3), num_lanes=(0, 4))
    out = model(batch)
    assert all(torch.isfinite(out[k]).all() for k in OUTPUT_KEYS)
    assert (out["lane_labels"][0] == -1).all() and (out["lane_labels"][1] >= 0).all()
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


# ---------------------------------------------------------------------------------------------
# Determinism
# ---------------------------------------------------------------------------------------------


def test_eval_is_deterministic_training_noise_is_fresh():
    model = small_model(use_map=True, dropout=0.0)
    batch = make_batch(num_lanes=(4, 2, 6))
    model.eval()
    torch.manual_seed(1)
    a = model(batch)
    torch.manual_seed(2)
    b = model(batch)
    assert torch.equal(a["loc"], b["loc"]) and torch.equal(a["pi"], b["pi"])
    model.train()
    c, d = model(batch), model(batch)
    assert not torch.equal(c["loc"], d["loc"])  # z ~ N(0, I) drawn afresh per mode
    assert torch.equal(c["pi"], d["pi"])  # π does not see the noise
    # the fixed evaluation noise is a function of the seed only
    other = small_model(use_map=True, seed=5)
    assert torch.equal(other.decoder.eval_noise, model.decoder.eval_noise)
    assert not torch.equal(LAformer(obs_len=T_H, pred_len=T_F, noise_seed=1).decoder.eval_noise,
                           model.decoder.eval_noise)
    assert torch.equal(LAformer(obs_len=T_H, pred_len=T_F, eval_noise="zeros").decoder.eval_noise,
                       torch.zeros(5, 2))
    assert "decoder.eval_noise" not in model.state_dict()


# ---------------------------------------------------------------------------------------------
# Parameter counts (documented in backbones/laformer/model.py)
# ---------------------------------------------------------------------------------------------


def test_parameter_counts_match_the_documented_breakdown():
    hd = count_parameters(LAformer(obs_len=5, pred_len=12, use_map=True))
    assert hd["total"] == 403_089
    assert hd["encoder.agent_subgraph"] == 55_040 and hd["encoder.lane_subgraph"] == 54_912
    assert hd["encoder.a2l"] == hd["encoder.l2a"] == 41_984
    assert hd["global_graph"] == 12_416
    assert hd["lane_aware"] == 103_884 and hd["lane_aware.lane_scorer"] == 15_564
    assert hd["decoder"] == 92_869 and hd["decoder.mode_proj"] == 41_920 and hd["decoder.pi_head"] == 12_737
    assert count_parameters(LAformer(obs_len=5, pred_len=12, use_map=True, refinement=True))["total"] == 453_651
    # official checkpoint: 482,003 = ours + 25,408 dead weights + 2,944 wider input rows
    assert 453_651 + 25_408 + (32 - AGENT_FEATURES) * 64 + (32 - 8) * 64 == 482_003
    free = count_parameters(LAformer(obs_len=5, pred_len=12))
    assert free["total"] == 139_845 and free["decoder.mode_proj"] == 21_440
    assert "lane_aware" not in free and "encoder.lane_subgraph" not in free
    k10 = count_parameters(LAformer(num_modes=10, obs_len=5, pred_len=12, use_map=True, lane_top_k=4,
                                    refinement=True))
    assert k10["total"] == 453_651 + 41_920  # official 523,923 − 482,003 = 41,920 as well
