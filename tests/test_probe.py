"""``pns probe`` (issue 36): d* against a cross-scene null, trivial tracers, the polyline trace, strata.

Expected values are worked out by hand (a scene of three candidates whose every distance is written below) or by
brute force (Python loops over segments), never with the code under test.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from pns_plugin.core.config import PnSConfig
from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.labels import polyline_distances, predecessor_labels
from pns_plugin.core.probe import (
    chance_hits,
    constant_velocity_future,
    cross_scene_pairs,
    cv_eq8,
    label_stability,
    nearest_ahead,
    nearest_now,
    nearest_trace_distance,
    null_partners,
)
from pns_plugin.data.spec import DataSpec


# ------------------------------------------------------------------------------------------ a hand-made scene
def _scene():
    """Successor 0 walks +x at 1 m/step, then turns up at x = 1; successor 1 has no candidate.

    Candidates (each a static or moving trace of 3 vertices):
    A: static at (-0.5, 1), behind and to the left: 1.118 m now, the nearest;
    B: static at (2.2, 0), straight ahead: 2.2 m now;
    C: came down x = 1 from (1, 3) to (1, 1): 1.414 m now, ahead (x > 0), the nearest ahead.
    True future Y = (1, 0.2), (1, 1), (1, 2): d to A = 1.700, 1.500, 1.803; to B = 1.217, 1.562, 2.332;
    to C (nearest vertex) = 0.8, 0, 0: labels C, C, C. Constant velocity: (1, 0), (2, 0), (3, 0): to B = 1.2,
    0.2, 0.8; to C = 1.0, 1.414, 2.236; to A = 1.803, 2.693, 3.640: CV-Eq.8 picks C, B, B.
    """
    succ_trace = torch.tensor([[[-2.0, 0.0], [-1.0, 0.0], [0.0, 0.0]],
                               [[5.0, 5.0], [5.0, 5.0], [5.0, 5.0]]])
    cand_trace = torch.tensor([[[-0.5, 1.0]] * 3, [[2.2, 0.0]] * 3, [[1.0, 3.0], [1.0, 2.0], [1.0, 1.0]]])
    future = torch.tensor([[[1.0, 0.2], [1.0, 1.0], [1.0, 2.0]], [[5.0, 5.0]] * 3])
    edges = CandidateEdges(torch.tensor([0, 0, 0]), torch.tensor([0, 1, 2]), 2, 3)
    return edges, succ_trace, cand_trace, future


def test_each_trivial_tracer_on_a_hand_made_scene():
    edges, succ_trace, cand_trace, future = _scene()
    labels = predecessor_labels(edges, future, cand_trace)
    assert labels.tolist() == [[2, 2, 2], [-1, -1, -1]]  # C at every step; no candidate, no label
    now, cand_now = succ_trace[:, -1], cand_trace[:, -1]
    assert nearest_now(edges, now, cand_now).tolist() == [0, -1]  # A
    heading = torch.tensor([0.0, float("nan")])
    assert nearest_ahead(edges, now, heading, cand_now).tolist() == [2, -1]  # C (A is behind)
    cv = cv_eq8(edges, succ_trace, None, cand_trace, None, 3)
    assert cv.tolist() == [[2, 1, 1], [-1, -1, -1]]  # C, B, B
    hits, n = chance_hits(edges, labels)
    assert n == 3 and hits == pytest.approx(3 * (1 / 3))
    assert label_stability(labels) == (1, 1)
    d = nearest_trace_distance(edges, future, cand_trace)
    assert d[0].tolist() == pytest.approx([0.8, 0.0, 0.0], abs=1e-6) and torch.isinf(d[1]).all()


def test_nearest_ahead_falls_back_to_nearest_now_without_a_heading_or_anyone_ahead():
    edges, succ_trace, cand_trace, _ = _scene()
    now, cand_now = succ_trace[:, -1], cand_trace[:, -1]
    assert nearest_ahead(edges, now, torch.tensor([float("nan"), 0.0]), cand_now).tolist() == [0, -1]
    # heading -x: only A (at x = -0.5) is ahead
    assert nearest_ahead(edges, now, torch.tensor([math.pi, 0.0]), cand_now).tolist() == [0, -1]
    # heading -y: nobody has y < 0, so the nearest now (A)
    assert nearest_ahead(edges, now, torch.tensor([-math.pi / 2, 0.0]), cand_now).tolist() == [0, -1]


def test_constant_velocity_uses_the_last_two_valid_observations():
    trace = torch.tensor([[[0.0, 0.0], [9.0, 9.0], [2.0, 0.0]],  # the middle step is masked: v = (2, 0) / 2
                          [[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]]])  # one valid step: v = 0
    mask = torch.tensor([[True, False, True], [False, False, True]])
    cv = constant_velocity_future(trace, mask, 2)
    assert cv.tolist() == [[[3.0, 0.0], [4.0, 0.0]], [[3.0, 4.0], [3.0, 4.0]]]


# ------------------------------------------------------------------------------------------ the null
def test_null_partners_are_another_scene_half_the_list_away():
    scene = torch.tensor([0, 0, 1, 1, 2, 2])
    assert null_partners(scene, torch.ones(6, dtype=torch.bool)).tolist() == [3, 4, 5, 0, 1, 2]
    # a partner in the same scene moves on to the next one that is not
    scene = torch.tensor([0, 0, 0, 0, 1, 1])
    assert null_partners(scene, torch.ones(6, dtype=torch.bool)).tolist() == [4, 4, 5, 4, 1, 2]
    # not eligible: no partner and never chosen
    eligible = torch.tensor([True, False, True, True, False, True])
    assert null_partners(torch.arange(6), eligible).tolist() == [3, -1, 5, 0, -1, 2]
    assert null_partners(torch.zeros(3, dtype=torch.long), torch.ones(3, dtype=torch.bool)).tolist() == [-1] * 3


def test_the_null_moves_both_sides_into_their_own_heading_frames():
    """Successor 0 at the origin heading +x will be at (1, 0); successor 1 stands at (10, 10) heading +y with one
    candidate 1 m ahead of it, at (10, 11): in their frames that candidate lies where successor 0 is going."""
    edges = CandidateEdges(torch.tensor([1]), torch.tensor([0]), 2, 1)
    origin = torch.tensor([[0.0, 0.0], [10.0, 10.0]])
    heading = torch.tensor([0.0, math.pi / 2])
    future = torch.tensor([[[1.0, 0.0]], [[10.0, 12.0]]])
    cand = torch.tensor([[[10.0, 11.0], [10.0, 11.0]]])
    pairs, fut, traces, masks = cross_scene_pairs(edges, torch.tensor([1, -1]), origin, heading, future, cand)
    assert pairs.successor_index.tolist() == [0] and masks is None
    d = nearest_trace_distance(pairs, fut, traces)
    assert d[0, 0].item() == pytest.approx(0.0, abs=1e-5) and math.isinf(d[1, 0].item())


def test_the_probe_is_deterministic():
    from pns_plugin.engine.probe import probe

    spec = DataSpec("world", None, batch_size=8, world={"num_scenes": 100})
    first = probe(spec, "test", resamples=200).to_dict()
    again = probe(DataSpec("world", None, batch_size=32, world={"num_scenes": 100}), "test", resamples=200).to_dict()
    first.pop("data_spec"), again.pop("data_spec")  # the batch size differs, nothing else may
    assert json.dumps(first, sort_keys=True) == json.dumps(again, sort_keys=True)


def test_present_on_the_world_and_absent_when_its_candidates_are_exchanged():
    """The world of the evidence (the demo's, where PnS lowers minFDE_20 by about 14 %) reads present; the same
    world with every successor given another scene's candidates reads absent."""
    from pns_plugin.apps.demo import DEMO_WORLD
    from pns_plugin.engine.probe import probe

    spec = DataSpec("world", None, batch_size=64, world={**DEMO_WORLD, "num_scenes": 1200})
    real, exchanged = probe(spec, "test", forms=("vertices",)), probe(spec, "test", forms=("vertices",), exchange=True)
    assert real.verdict == "present", real.forms["vertices"]["p_ci95"]
    assert exchanged.verdict == "absent", exchanged.forms["vertices"]["p_ci95"]
    # exchanged: the real candidates are another scene's, so they are no nearer than the null's
    lo, hi = exchanged.forms["vertices"]["p_ci95"]
    assert lo < 0.5 < hi


# ------------------------------------------------------------------------------------------ the polyline trace
def _point_segment(p, a, b, distance):
    """Brute force: L2 by the clamped projection; L1 by ternary search on the (convex) segment parameter."""
    def at(s):
        q = (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))
        return math.hypot(p[0] - q[0], p[1] - q[1]) if distance == "l2" else abs(p[0] - q[0]) + abs(p[1] - q[1])

    lo, hi = 0.0, 1.0
    for _ in range(200):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        lo, hi = (lo, m2) if at(m1) <= at(m2) else (m1, hi)
    return min(at(0.0), at(1.0), at((lo + hi) / 2))


@pytest.mark.parametrize("distance", ["l2", "l1"])
def test_polyline_distance_and_labels_against_a_brute_force_loop(distance):
    g = torch.Generator().manual_seed(3)
    s, c, t_f, t_h, e = 6, 10, 4, 5, 40
    future = torch.randn(s, t_f, 2, generator=g) * 3
    trace = torch.randn(c, t_h, 2, generator=g) * 3
    mask = torch.rand(c, t_h, generator=g) > 0.3
    mask[0] = False  # never observed
    mask[1] = False
    mask[1, 3] = True  # one observation: a point
    edges = CandidateEdges(torch.randint(0, s, (e,), generator=g), torch.randint(0, c, (e,), generator=g), s, c)
    d = polyline_distances(edges, future, trace, mask, distance)
    want = torch.full((e, t_f), math.inf)
    for k in range(e):
        pts = [trace[edges.candidate_index[k], v].tolist() for v in range(t_h) if mask[edges.candidate_index[k], v]]
        segs = list(zip(pts, pts[1:])) or [(p, p) for p in pts]
        for t in range(t_f):
            y = future[edges.successor_index[k], t].tolist()
            if segs:
                want[k, t] = min(_point_segment(y, a, b, distance) for a, b in segs)
    assert torch.allclose(d, want, atol=1e-4)
    labels = predecessor_labels(edges, future, trace, mask, distance=distance, trace="polyline")
    for i in range(s):
        mine = [k for k in range(e) if edges.successor_index[k] == i]
        for t in range(t_f):
            finite = [k for k in mine if math.isfinite(want[k, t])]
            if not finite:
                assert labels[i, t] == -1
                continue
            best = min(want[k, t].item() for k in finite)
            assert want[labels[i, t], t].item() == pytest.approx(best, abs=1e-4)


def test_the_polyline_is_an_extension_and_the_vertex_default_is_unchanged():
    cfg = PnSConfig.paper(label_trace="polyline")
    assert cfg.form == "extended" and cfg.extensions() == ["polyline_trace"]
    assert "label_trace" not in PnSConfig().to_dict() and "label_trace" not in PnSConfig.paper().to_dict()
    assert PnSConfig.from_dict(cfg.to_dict()) == cfg and cfg.to_dict()["label_trace"] == "polyline"
    edges, _, cand_trace, future = _scene()
    assert predecessor_labels(edges, future, cand_trace).tolist() == \
        predecessor_labels(edges, future, cand_trace, trace="vertices").tolist()
    # a 2 Hz car P whose trace vertices are 4 m apart, (-2, 0) and (2, 0), and a pedestrian Q standing at (0, 1.5);
    # the successor will be at (0, 0.5): 2.06 m from P's nearest vertex but 0.5 m from its segment, 1.0 m from Q
    edges = CandidateEdges(torch.tensor([0, 0]), torch.tensor([0, 1]), 1, 2)
    traces = torch.tensor([[[-2.0, 0.0], [2.0, 0.0]], [[0.0, 1.5], [0.0, 1.5]]])
    y = torch.tensor([[[0.0, 0.5]]])
    assert predecessor_labels(edges, y, traces).tolist() == [[1]]  # vertices: Q
    assert predecessor_labels(edges, y, traces, trace="polyline").tolist() == [[0]]  # polyline: P
    # the module passes its label_trace to the labels
    from pns_plugin.core.module import PnSInputs, PnSModule

    for label_trace, want in (("vertices", [[1]]), ("polyline", [[0]])):
        module = PnSModule(4, 1, PnSConfig(label_trace=label_trace))
        out = module(PnSInputs(torch.zeros(1, 4), torch.zeros(2, 4), edges, torch.tensor([[[0.0, -1.0], [0.0, 0.0]]]),
                               traces, successor_tokens=torch.zeros(1, 2, 4), successor_future=y))
        assert out.labels.tolist() == want


# ------------------------------------------------------------------------------------------ beside a model
def _tiny(backbone: str, dataset: str, form: str = "paper"):
    from pns_plugin.engine.models import ModelSpec, build_model

    torch.manual_seed(0)
    pns = PnSConfig.from_form(form).to_dict()
    spec = ModelSpec(backbone, dict(hidden_dim=8, num_modes=3, obs_len=8, pred_len=12), pns)
    return build_model(spec), DataSpec(dataset, None, batch_size=8, world={"num_scenes": 50}), pns


@pytest.mark.parametrize("backbone, dataset", [("gatraj", "world"), ("laformer", "world_targets")])
def test_tracers_beside_the_accuracy_score_the_model_s_own_labels(backbone, dataset):
    """evaluate(tracers=True) scores them on the labels the model's PnS computed; trivial_tracers from the data
    alone (no forward) gives the same numbers, so `pns train` and `pns demo` can print them too."""
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.evaluation import evaluate
    from pns_plugin.engine.probe import TRACER_KEYS, trivial_tracers
    from pns_plugin.engine.strata import PerTargetRecorder, strata_metrics

    model, data, pns = _tiny(backbone, dataset)
    recorder = PerTargetRecorder()
    metrics = evaluate(model, build_loader(data, "test"), (3, 1), tracers=True, per_target=recorder)
    assert set(TRACER_KEYS) <= set(metrics) and 0 <= metrics["tracer_chance_acc"] < metrics["tracer_cv_eq8_acc"]
    assert trivial_tracers(data, "test", pns) == {k: metrics[k] for k in TRACER_KEYS}
    plain = evaluate(model, build_loader(data, "test"), (3, 1))
    assert not set(TRACER_KEYS) & set(plain)  # off by default: training's evaluation keeps its keys
    rows = recorder.rows
    assert len(rows) == metrics["num_agents"] and len({(r["sample_id"], r["agent_id"]) for r in rows}) == len(rows)
    assert sum(r["minADE_3"] for r in rows) / len(rows) == pytest.approx(metrics["minADE_3"], rel=1e-6)
    strata = strata_metrics(rows, (3, 1))
    assert strata["with_predecessor"]["num_agents"] + strata["without_predecessor"]["num_agents"] == len(rows)


def test_per_target_predecessor_fraction_by_hand():
    """One scene of two pedestrians walking +x at 0.1 m per step, 1.05 m apart: the one behind walks along the
    other's trace (its future x = 0.8 … 1.9 against the trace x = 1.05 … 1.75: d* ≤ 0.25 m at every step); the one
    ahead has nobody's trace ahead (future x = 1.85 … 2.95 against x = 0 … 0.7: d* ≥ 1.15 m)."""
    from pns_plugin.data.types import SceneBatch
    from pns_plugin.engine.probe import geometry_of, predecessor_fraction

    xs = torch.arange(20, dtype=torch.float32) * 0.1  # 0.1 m per step, 8 observed + 12 future
    ahead = torch.stack([xs + 1.05, torch.zeros(20)], -1)
    behind = torch.stack([xs, torch.zeros(20)], -1)
    batch = SceneBatch(torch.stack([behind, ahead]), torch.zeros(2, dtype=torch.long), 1)
    g = geometry_of(batch)
    assert predecessor_fraction(g).tolist() == [1.0, 0.0]


# ------------------------------------------------------------------------------------------ the CLI
def test_pns_probe_writes_its_three_files(tmp_path, capsys):
    from pns_plugin.apps.cli import main

    out = tmp_path / "probe"
    assert main(["probe", "--dataset", "world", "--world-scenes", "60", "--resamples", "100", "--out", str(out),
                 "--no-progress"]) == 0
    payload = json.loads((out / "probe.json").read_text())
    assert payload["verdict"] in ("present", "weak", "absent") and set(payload["forms"]) == {"vertices", "polyline"}
    assert payload["declared"]["verdict_rules"]["present"].startswith("95 % CI lower bound")
    for form in payload["forms"].values():
        assert set(form["tracers"]) == {"chance", "nearest_now", "nearest_ahead", "cv_eq8"}
    assert (out / "probe.png").stat().st_size > 10_000 and "Predecessor structure" in (out / "probe.md").read_text()
    assert "Predecessor structure" in capsys.readouterr().out
    assert main(["probe", "--dataset", "world", "--resamples", "0"]) == 2
    assert capsys.readouterr().err.startswith("pns: error: --resamples must be >= 1")


def test_pns_eval_prints_the_tracers_and_writes_per_target_rows(tmp_path, capsys):
    from pns_plugin.apps.cli import main

    run = tmp_path / "run"
    assert main(["train", "--backbone", "gatraj", "--dataset", "world", "--world-scenes", "40", "--hidden-dim", "8",
                 "--num-modes", "3", "--epochs", "1", "--max-steps-per-epoch", "2", "--batch-size", "8",
                 "--pns-form", "paper", "--device", "cpu", "--no-progress", "--out", str(run)]) == 0
    trained = capsys.readouterr().out
    assert "tracing top-1 " in trained and "; CV-Eq.8 " in trained and "; chance " in trained
    rows = tmp_path / "rows.csv"
    assert main(["eval", str(run / "last.pt"), "--device", "cpu", "--out", str(tmp_path / "e.json"),
                 "--per-target", str(rows), "--strata", "predecessor"]) == 0
    lines = capsys.readouterr().out.splitlines()
    metrics = next(ln for ln in lines if "=" in ln)
    assert "pns_top1_acc=" in metrics and "tracer_" not in metrics  # the line INDEX.json records is unchanged
    tracing = lines[lines.index(metrics) + 1]
    assert tracing.startswith("tracing top-1 ") and "=" not in tracing and "nearest ahead" in tracing
    assert any(ln.startswith("with a predecessor (n = ") for ln in lines)
    saved = json.loads((tmp_path / "e.json").read_text())
    # the metrics keep a training evaluation's keys; the tracers sit beside them
    assert not any(k.startswith("tracer_") for k in saved["metrics"])
    assert set(saved["trivial_tracers"]) == {"tracer_cv_eq8_acc", "tracer_nearest_now_acc",
                                             "tracer_nearest_ahead_acc", "tracer_chance_acc"}
    header, *body = rows.read_text().splitlines()
    assert header.startswith("sample_id,agent_id,has_predecessor_fraction,has_predecessor,minADE_")
    assert len(body) == saved["metrics"]["num_agents"]
    strata = saved["strata"]["predecessor"]
    assert strata["with_predecessor"]["num_agents"] + strata["without_predecessor"]["num_agents"] == len(body)
    assert main(["eval", str(run / "last.pt"), "--device", "cpu", "--out", str(tmp_path / "f.json"),
                 "--per-target", str(tmp_path / "rows.txt")]) == 2
    assert "must end in .jsonl or .csv" in capsys.readouterr().err


def test_pns_reproduce_probes_stamps_command_and_commit(tmp_path):
    from pns_reproductions.probes import main

    assert main(["--only", "world_test", "--out", str(tmp_path), "--allow-dirty"]) == 0
    payload = json.loads((tmp_path / "world_test" / "probe.json").read_text())
    assert payload["command"] == "pns probe --dataset world --out world_test"
    assert len(payload["provenance"]["commit"]) == 40 and "tree_clean" in payload["provenance"]
    index = (tmp_path / "README.md").read_text()
    assert "| [world_test](world_test/probe.md) |" in index and payload["verdict"] in index


def test_the_readme_table_of_where_predecessors_exist_is_the_committed_probes():
    """Every row of the first screen's "Where predecessors exist" table states its probes' verdict, P(real < null)
    with its CI and the CV-Eq.8 / chance accuracies, as the committed probe.json files hold them."""
    import json
    import pathlib
    import re

    repo = pathlib.Path(__file__).resolve().parents[1]
    probes = repo / "reproductions" / "results" / "probes" / "predecessor"
    text = (repo / "README.md").read_text()
    table = text.split("**Where predecessors exist**", 1)[1].split("\n\n", 2)[1]
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    folders = {"predecessor world (demo)": ["world_demo_test"],
               "Argoverse 1, focal, 2 Hz": ["argoverse1_focal_2hz_test"],
               "ETH/UCY zara2": ["eth_ucy_zara2_test"], "ETH/UCY univ": ["eth_ucy_univ_test"],
               "ETH/UCY zara1": ["eth_ucy_zara1_test"], "ETH/UCY hotel": ["eth_ucy_hotel_test"],
               "av2_sensor; nuScenes-mini": ["av2_sensor_test", "nuscenes_mini_test"]}
    assert [r[0].strip("| ") for r in rows] == list(folders)
    for row in rows:
        names = folders[row[0].strip("| ")]
        payloads = [json.loads((probes / n / "probe.json").read_text())["forms"]["vertices"] for n in names]
        verdicts = [v.strip("* ") for v in row[1].split(";")]
        assert verdicts == [p["verdict"] for p in payloads], row
        ps = [p.strip() for p in row[2].split(";")]
        for quoted, p in zip(ps, payloads):
            value = f"{p['p_real_below_null']:.3f}"
            if "[" in quoted:
                value += f" [{p['p_ci95'][0]:.3f}, {p['p_ci95'][1]:.3f}]"
            assert quoted == value, (row[0], quoted, value)
        tracers = [t.strip() for t in row[3].split(";")]
        for quoted, p in zip(tracers, payloads):
            _, cv, chance = (x.strip() for x in quoted.split("/"))
            assert (cv, chance) == (f"{p['tracers']['cv_eq8']:.2f}", f"{p['tracers']['chance']:.2f}"), row[0]
        assert re.match(r"[\d.–]+", row[2].strip())


def test_the_readme_world_row_quotes_the_dose_response_and_the_xk_shares():
    """The world row's effect cell: the paper form's minFDE_20 change vs GATraj at the demo's p = 0.1 and with no
    predecessors (p = 1), as dose_response.json holds them, and X^K's share of each from the committed share files."""
    import json
    import pathlib

    repo = pathlib.Path(__file__).resolve().parents[1]
    results = repo / "reproductions" / "results"
    row = next(line for line in (repo / "README.md").read_text().splitlines()
               if line.startswith("| predecessor world (demo) |"))
    effects = json.loads((results / "dose_response" / "dose_response.json").read_text())["effects"]

    def quoted(p: float) -> tuple[str, str]:
        entry = next(e for e in effects if e["p"] == p and e["comparison"] == "paper form vs GATraj"
                     and e["metric"] == "minFDE_20")
        lo, hi = entry["ci95"]
        change = f"{entry['relative_change_mean']:+.1f} % [{lo:+.1f}, {hi:+.1f}]".replace("-", "−")
        name = "p1" if p == 1.0 else f"p{p:g}"
        share = json.loads((results / "interventions" / "dose" / f"share_{name}_paper_vs_gatraj.json").read_text())
        metrics = share["metrics"]["minFDE_20"]
        assert abs(metrics["effect"]["mean"] - entry["relative_change_mean"]) < 1e-9  # the same runs
        return change.lstrip("+"), f"{metrics['share']:.2f}"

    for p in (0.1, 1.0):
        change, share = quoted(p)
        assert f"{change} (n = 3, needs –)" in row and f"share {share}" in row, (p, change, share)
