"""Bad input, faults and edge cases for every loader and for the `pns` entry points.

Each case gives a clear error naming what is wrong and where (file, line/column or row, field), or a
documented, counted skip, or — for edge cases that are valid data — finite outputs. ``CASES`` is a
table (id, what is fed, what must come out) so that it can also be printed as a report.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from pns_plugin.apps.cli import main
from pns_plugin.data.errors import DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.pedestrian.eth_ucy import (
    SceneDataset,
    collate_scenes,
    load_eth_ucy,
    read_sgan_txt,
    read_srlstm_csv,
)
from pns_plugin.data.vehicle.sample import UnusableSampleError
from pns_plugin.data.windows import extract_windows
from pns_plugin.engine.checkpoint import save_checkpoint
from pns_plugin.registry import UnknownModelError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "cache"))


# ============================================================================ builders
def sgan_rows(n_peds: int = 2, n_frames: int = 20, offset: float = 0.0, spacing: float = 1.0) -> list[str]:
    return [f"{10 * f}\t{p}\t{offset + 0.4 * f + spacing * p:.4f}\t{offset + spacing * 0.3 * p:.4f}"
            for f in range(n_frames) for p in range(n_peds)]


def write(path: Path, lines: list[str] | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(lines if isinstance(lines, str) else "\n".join(lines) + "\n")
    return path


AV1_HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def av1_rows(offset: float = 0.0, others: int = 1, agent_steps=range(50), extra: tuple = ()) -> list[str]:
    rows = [AV1_HEADER]
    for k in range(50):
        ts = f"{100.0 + 0.1 * k:.3f}"
        if k in agent_steps:
            rows.append(f"{ts},a-1,AGENT,{offset + 10 + k * 1.0!r},{offset + 20 + k * 0.5!r},PIT")
        for j in range(others):
            rows.append(f"{ts},o-{j},OTHERS,{offset + 12 + j + k * 0.8!r},{offset + 21 + k * 0.4!r},PIT")
    return rows + list(extra)


def av2_scenario(folder: Path, offset: float = 0.0, mutate: Callable[[dict], None] | None = None,
                 lanes: list | None = None) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: dict[str, list] = {k: [] for k in ("observed", "track_id", "object_type", "timestep", "position_x",
                                              "position_y", "heading", "scenario_id", "focal_track_id")}
    for tr in range(3):
        for t in range(80):
            cols["observed"].append(t < 50)
            cols["track_id"].append(f"t{tr}")
            cols["object_type"].append("vehicle")
            cols["timestep"].append(t)
            cols["position_x"].append(offset + 100.0 + 4 * tr + 0.9 * t)
            cols["position_y"].append(offset + 200.0 + tr)
            cols["heading"].append(0.0)
            cols["scenario_id"].append("syn")
            cols["focal_track_id"].append("t0")
    if mutate is not None:
        mutate(cols)
    folder.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), folder / "scenario_syn.parquet")
    if lanes is None:
        lanes = [[{"x": offset + 90.0 + i, "y": offset + 200.0} for i in range(60)]]
    segs = {str(i): {"id": i, "is_intersection": False, "centerline": line} for i, line in enumerate(lanes)}
    (folder / "log_map_archive_syn.json").write_text(json.dumps({"lane_segments": segs}))
    return folder


def gatraj_pns(thresholds: bool = False):
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.engine.models import ModelSpec, build_model

    torch.manual_seed(0)
    pns = (PnSConfig.paper_thresholds() if thresholds else PnSConfig()).to_dict()
    return build_model(ModelSpec("gatraj", dict(hidden_dim=16, num_modes=4), pns))


def forward_finite(model, batch):
    """Train-mode loss + gradients and eval-mode predictions, all finite; returns the PnS trace."""
    from pns_plugin import pns_output

    model.train()
    out = model(batch)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    trace = pns_output(model)
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    assert torch.isfinite(pred["loc"]).all() and torch.isfinite(pred["pi"]).all()
    return trace


# ============================================================================ the table
@dataclass
class Case:
    id: str
    fed: str
    run: Callable[[Path], object]
    error: type[BaseException] | None = None
    match: str = ""  # regex the message must contain (with {tmp} for the folder)
    check: Callable[[object], None] | None = None
    outcome: str = ""  # for the report: what it gives when it does not raise


def _txt(tmp, lines):
    return read_sgan_txt(write(tmp / "f.txt", lines))


def _windows(tmp, lines, **kw):
    return extract_windows(_txt(tmp, lines), 10, **kw)


def _single_obs(tmp):
    base = _windows(tmp, sgan_rows(2))
    more = _windows(tmp, sgan_rows(2) + ["50\t7\t3.0\t3.0"])  # ped 7 seen once
    assert more.equals(base) and 7 not in more.agent_ids
    return more


def _one_agent_scene(tmp):
    ws = _windows(tmp, sgan_rows(1))
    assert ws.num_windows == 1 and ws.num_single_agent_windows == 1
    assert _windows(tmp, sgan_rows(1), min_agents=2).num_windows == 0
    trace = forward_finite(gatraj_pns(), collate_scenes([SceneDataset(ws)[0]]))
    assert trace.edges.num_edges == 0 and float(trace.loss or 0.0) == 0.0
    return ws


def _all_filtered(tmp):
    ws = _windows(tmp, sgan_rows(3, spacing=1000.0))  # 1 km apart: nobody within 20 m
    trace = forward_finite(gatraj_pns(thresholds=True), collate_scenes([SceneDataset(ws)[0]]))
    assert trace.edges.num_edges == 0 and trace.labelled == 0
    near = forward_finite(gatraj_pns(thresholds=True), collate_scenes([SceneDataset(_windows(tmp, sgan_rows(3)))[0]]))
    assert near.edges.num_edges > 0  # the filter does keep close candidates
    return trace


def _shuffled_eth(tmp):
    rows = sgan_rows(3, 25)
    rng = np.random.default_rng(0)
    shuffled = [rows[i] for i in rng.permutation(len(rows))]
    a, b = _windows(tmp, rows), extract_windows(read_sgan_txt(write(tmp / "g.txt", shuffled)), 10)
    assert a.equals(b) and a.num_windows == 6
    return b


def _eth_cli_error(tmp):
    root = tmp / "root"
    for split in ("train", "val", "test"):
        write(root / "eth_ucy_sgan" / "zara1" / split / "a.txt", sgan_rows(2, 25))
    write(root / "eth_ucy_sgan" / "zara1" / "train" / "b.txt", sgan_rows(2, 25)[:7] + ["70\t0\t2.8\tnan"])
    code = main(["train", "--dataset", "eth_ucy", "--protocol", "sgan", "--subset", "zara1", "--data-root", str(root),
                 "--epochs", "1", "--no-progress", "--out", str(tmp / "run"), "--device", "cpu"])
    assert code == 2 and not (tmp / "run").exists()
    cache = Path(os.environ["PNS_CACHE_DIR"])
    assert not cache.exists() or not [p for p in cache.iterdir()]  # nothing cached from the failed split
    return code


def _av1(tmp, rows, name="1.csv"):
    from pns_plugin.data.vehicle import argoverse1 as av1

    return av1.load_argoverse1_file(write(tmp / name, rows))


def _av1_shuffled(tmp):
    """Rows shuffled: Argoverse 1 lists every row of a timestamp before any later one, so a file whose
    TIMESTAMP runs backwards is refused at the first such line (issue 35: it used to load silently)."""
    rows = av1_rows(others=2)
    rng = np.random.default_rng(1)
    body = [rows[1:][i] for i in rng.permutation(len(rows) - 1)]
    stamps = [float(r.split(",")[0]) for r in body]
    first = next(i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1])  # by hand: line first + 2
    with pytest.raises(DataFormatError, match=rf"2\.csv, line {first + 2}, column 1 \(field 'TIMESTAMP'\): "
                                              rf"TIMESTAMP {stamps[first]!r} is earlier than {stamps[first - 1]!r} "
                                              rf"on line {first + 1}; expected the rows in non-decreasing TIMESTAMP"):
        _av1(tmp, [AV1_HEADER] + body, "2.csv")
    return _av1(tmp, rows)  # the same rows in file order load


def _av1_huge(tmp):
    a, b = _av1(tmp, av1_rows()), _av1(tmp, av1_rows(offset=1e7), "2.csv")
    assert np.abs(a.agents - b.agents).max() < 1e-6 and np.abs(a.future - b.future).max() < 1e-6
    assert b.origin[0] > 1e7
    return b


def _av1_single_obs_neighbour(tmp):
    rows = av1_rows()
    rows.insert(rows.index(next(r for r in rows if r.startswith("100.600,"))), "100.500,o-once,OTHERS,16.0,23.0,PIT")
    s = _av1(tmp, rows)  # in its timestamp's place: rows run forwards in time
    assert s.num_neighbours == 2 and sorted(s.agent_mask.sum(1).tolist()) == [1, 20, 20]
    return s


def _av1_counted_skips(tmp):
    from pns_plugin.data.vehicle import argoverse1 as av1

    folder = tmp / "root" / av1.DATASET_DIR / "data"
    write(folder / "1.csv", av1_rows())
    write(folder / "2.csv", av1_rows(agent_steps={49}))  # the target seen once
    write(folder / "3.csv", av1_rows(extra=(av1_rows()[1],)))  # a duplicated row
    write(folder / "4.csv", av1_rows(others=0))  # one agent: valid, zero neighbours
    samples, report = av1.load_argoverse1("all", tmp / "root", cache_dir=tmp / "c", progress=False)
    assert [s.sample_id for s in samples] == ["1", "4"] and samples[1].num_neighbours == 0
    assert dict(report.skipped) == {"incomplete_agent": 1, "bad_format": 1}
    assert "3.csv, line 102: duplicated" in report.examples["bad_format"][0]
    return report.summary()


def _av1_all_skipped_cli(tmp):
    from pns_plugin.data.vehicle import argoverse1 as av1

    folder = tmp / "root" / av1.DATASET_DIR / "data"
    for i in range(1, 13):
        write(folder / f"{i}.csv", av1_rows(agent_steps=range(10)))
    with pytest.warns(UserWarning, match="skipped"):
        code = main(["train", "--dataset", "argoverse1", "--backbone", "laformer", "--data-root", str(tmp / "root"),
                     "--epochs", "1", "--no-progress", "--out", str(tmp / "run"), "--device", "cpu"])
    assert code == 2 and not (tmp / "run").exists()
    return code


def _av2(tmp, **kw):
    from pns_plugin.data.vehicle import argoverse2 as av2

    return av2.load_argoverse2_scenario(av2_scenario(tmp / "scen", **kw))


def _set(column, index, value):
    def mutate(cols):
        cols[column][index] = value
    return mutate


def _dup_row(cols):
    for v in cols.values():
        v.append(v[7])


def _av2_shuffled(tmp):
    base = _av2(tmp)
    rng = np.random.default_rng(2)

    def shuffle(cols):
        order = rng.permutation(len(cols["timestep"]))
        for k in cols:
            cols[k][:] = [cols[k][i] for i in order]

    from pns_plugin.data.vehicle import argoverse2 as av2

    s = av2.load_argoverse2_scenario(av2_scenario(tmp / "shuf", mutate=shuffle))
    assert np.array_equal(s.agents[0], base.agents[0]) and np.array_equal(s.future, base.future)
    assert sorted(map(tuple, s.agents[:, -1].tolist())) == sorted(map(tuple, base.agents[:, -1].tolist()))
    return s


def _av2_huge(tmp):
    from pns_plugin.data.vehicle import argoverse2 as av2

    base = _av2(tmp)
    s = av2.load_argoverse2_scenario(av2_scenario(tmp / "huge", offset=1e7))
    assert np.abs(s.agents - base.agents).max() < 1e-6 and np.abs(s.lanes - base.lanes).max() < 1e-5
    return s


def _av2_focal_once(tmp):
    def keep_now_only(cols):
        keep = [i for i, (tr, t) in enumerate(zip(cols["track_id"], cols["timestep"])) if tr != "t0" or t >= 49]
        for k in cols:
            cols[k][:] = [cols[k][i] for i in keep]

    s = _av2(tmp, mutate=keep_now_only)
    assert s.agent_mask[0].sum() == 1 and s.agent_mask[0, -1] and s.future_mask.all()
    return s


def _av2_nan_lane(tmp):
    from pns_plugin.data.vehicle import argoverse2 as av2

    lanes = [[{"x": 90.0 + i, "y": 200.0} for i in range(60)], [{"x": float("nan"), "y": 1.0}, {"x": 2.0, "y": 3.0}],
             [{"x": 1.0, "y": 1.0}]]
    folder = av2_scenario(tmp / "lanes", lanes=lanes)
    amap = av2.read_av2_map(folder / "log_map_archive_syn.json")
    assert len(amap.centerlines) == 1 and amap.skipped_lanes == 2
    return amap


@pytest.fixture(scope="module")
def nuscenes_root(tmp_path_factory):
    pytest.importorskip("nuscenes", reason="nuscenes-devkit is not installed")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from nuscenes_fixture import build_nuscenes_fixture

    return build_nuscenes_fixture(tmp_path_factory.mktemp("nus"), "v1.0-mini")


CASES = [
    # --- ETH/UCY (Social-GAN txt / SR-LSTM csv) ----------------------------------------------------
    Case("eth-malformed-row", "txt row '20 1 abc 2'", lambda t: _txt(t, sgan_rows(1, 2) + ["20\t1\tabc\t2"]),
         DataFormatError, r"f\.txt, line 3, column 3 \(field 'x'\): found 'abc', which is not a number"),
    Case("eth-wrong-columns", "txt row with 3 columns", lambda t: _txt(t, sgan_rows(1, 2) + ["20\t1\t2.0"]),
         DataFormatError, r"f\.txt, line 3: found 3 columns"),
    Case("eth-nan", "txt y = nan", lambda t: _txt(t, sgan_rows(1, 2) + ["20\t0\t1.0\tnan"]),
         DataFormatError, r"line 3, column 4 \(field 'y'\): found nan; expected a finite number"),
    Case("eth-inf", "csv x = inf", lambda t: read_srlstm_csv(write(t / "p.csv", "0,10\n1,1\ninf,2\n3,4\n")),
         DataFormatError, r"p\.csv, line 3, column 1 \(field 'x'\): found inf"),
    Case("eth-duplicate", "txt (frame 10, ped 1) twice",
         lambda t: _txt(t, sgan_rows(2, 3) + ["10\t1\t5.0\t5.0"]),
         DataFormatError, r"line 7: duplicated \(frame, ped\) pair \(10, 1\), also at line 4"),
    Case("eth-huge-1e7", "txt x = 1e7 m", lambda t: _txt(t, ["0\t1\t1e7\t2.0", "10\t1\t1.5\t2.1"]),
         DataFormatError, r"line 1, column 3 \(field 'x'\): found 10000000.0 m; expected \|x\| <= 100000 m"),
    Case("eth-huge-csv", "csv y = -2e7 m", lambda t: read_srlstm_csv(write(t / "p.csv", "0,10\n1,1\n1,2\n3,-2e7\n")),
         DataFormatError, r"p\.csv, line 4, column 2 \(field 'y'\): found -20000000.0 m"),
    Case("eth-empty-file", "empty txt", lambda t: _txt(t, ""), EmptySplitError, r"f\.txt.*file is empty"),
    Case("eth-non-monotonic", "rows in random frame order", _shuffled_eth,
         outcome="same windows as the sorted file (the reader sorts by (ped, frame); documented in windows.py)"),
    Case("eth-single-observation", "a pedestrian seen in one frame", _single_obs,
         outcome="not in any window (only complete 20-sample tracks, documented); other windows unchanged"),
    Case("eth-one-agent-scene", "a scene with one pedestrian", _one_agent_scene,
         outcome="kept (GATraj) / dropped with min_agents=2; PnS has 0 candidates; loss, grads, outputs finite"),
    Case("eth-all-filtered", "3 agents 1 km apart, PnSConfig.paper_thresholds()", _all_filtered,
         outcome="0 candidate edges, 0 labelled steps, L_PnS = 0; loss, grads, outputs finite"),
    Case("eth-cli-bad-file", "`pns train --protocol sgan` over a split with a NaN row", _eth_cli_error,
         match=r"^pns: error: .*train/b\.txt, line 8, column 4 \(field 'y'\): found nan; expected a finite number$",
         outcome="`pns: error: <file>, line 8, column 4 (field 'y'): found nan...`, exit 2, no run folder, no cache"),
    Case("eth-unknown-subset", "load_eth_ucy('nowhere', ...)", lambda t: load_eth_ucy("nowhere", "test", data_root=t),
         InvalidChoiceError, r"unknown subset 'nowhere'; valid subsets are: 'eth', 'hotel'"),
    Case("eth-missing-root", "data root that does not exist",
         lambda t: load_eth_ucy("zara1", "test", data_root=t / "nope"), DataRootError, r"nope.*does not exist"),
    # --- Argoverse 1 ------------------------------------------------------------------------------------
    Case("av1-malformed-row", "X = 'abc'", lambda t: _av1(t, av1_rows()[:3] + ["100.1,a-1,AGENT,abc,2,PIT"]),
         DataFormatError, r"1\.csv, line 4, column 4 \(field 'X'\): non-numeric value 'abc'"),
    Case("av1-wrong-columns", "a row with 4 cells", lambda t: _av1(t, av1_rows()[:3] + ["100.1,a-1,AGENT,2"]),
         DataFormatError, r"1\.csv, line 4: expected 6 cells"),
    Case("av1-nan", "Y = NaN", lambda t: _av1(t, av1_rows()[:3] + ["100.1,o-9,OTHERS,1,NaN,PIT"]),
         DataFormatError, r"line 4, column 5 \(field 'Y'\): empty, NaN or infinite"),
    Case("av1-duplicate", "(TIMESTAMP, TRACK_ID) twice", lambda t: _av1(t, av1_rows(extra=(av1_rows()[1],))),
         DataFormatError, r"1\.csv, line 102: duplicated \(TIMESTAMP, TRACK_ID\) pair \(100.0, a-1\), also on line 2"),
    Case("av1-huge-1e300", "X = 1e300", lambda t: _av1(t, av1_rows(offset=1e300)),
         DataFormatError, r"line 2, column 4 \(field 'X'\): value 1e\+300 in column X is beyond 1e\+09 m"),
    Case("av1-huge-1e7", "every coordinate + 1e7 m", _av1_huge,
         outcome="the same target-frame sample (max difference < 1e-6 m: float64 until the target frame)"),
    Case("av1-non-monotonic", "rows shuffled", _av1_shuffled,
         outcome="DataFormatError naming the first line whose TIMESTAMP is earlier than the line above it"),
    Case("av1-single-obs-neighbour", "a neighbour seen at one step", _av1_single_obs_neighbour,
         outcome="kept, 1 valid step masked in"),
    Case("av1-single-obs-target", "the AGENT seen at one step", lambda t: _av1(t, av1_rows(agent_steps={49})),
         UnusableSampleError, r"the AGENT track a-1 has 1 of the 50 steps"),
    Case("av1-counted-skips", "load_argoverse1 over good/bad/one-agent files", _av1_counted_skips,
         outcome="2 samples; skipped counted by reason {incomplete_agent: 1, bad_format: 1} with the messages"),
    Case("av1-all-skipped-cli", "`pns train --dataset argoverse1` where every file is unusable",
         _av1_all_skipped_cli, match=r"^pns: error: split 'train': no usable sample \(argoverse1/train: 0 samples "
                                     r"from \d+ inputs, \d+ skipped \(incomplete_agent: \d+\)",
         outcome="warning with the counts, then `pns: error: split 'train': no usable "
                                       "sample (... skipped (incomplete_agent: N) ...)`, exit 2"),
    # --- Argoverse 2 ------------------------------------------------------------------------------------
    Case("av2-duplicate", "(track_id, timestep) twice", lambda t: _av2(t, mutate=_dup_row),
         DataFormatError, r"scenario_syn\.parquet \(field 'timestep'\): duplicated \(track_id, timestep\) pair "
                          r"\(t0, 7\) at rows 7 and 240"),
    Case("av2-nan", "position_x = NaN", lambda t: _av2(t, mutate=_set("position_x", 3, float("nan"))),
         DataFormatError, r"\(field 'position_x'\): null, NaN or infinite value in column position_x at row 3"),
    Case("av2-inf-heading", "heading = inf", lambda t: _av2(t, mutate=_set("heading", 0, float("inf"))),
         DataFormatError, r"null, NaN or infinite value in column heading at row 0"),
    Case("av2-huge-1e300", "position_y = 1e300", lambda t: _av2(t, mutate=_set("position_y", 5, 1e300)),
         DataFormatError, r"value 1e\+300 in column position_y at row 5 is beyond 1e\+09 m"),
    Case("av2-fractional-step", "timestep 0.5",
         lambda t: _av2(t, mutate=lambda c: c.update(timestep=[float(x) for x in c["timestep"]]) or
                        _set("timestep", 0, 0.5)(c)),
         DataFormatError, r"timestep 0\.5 at row 0 is not an integer"),
    Case("av2-huge-step", "timestep 1e9 (was a 864 GiB allocation)",
         lambda t: _av2(t, mutate=_set("timestep", 3, 10**9)),
         DataFormatError, r"timestep 1000000000 out of range; expected 0 <= timestep < 10000"),
    Case("av2-huge-1e7", "positions and lanes + 1e7 m", _av2_huge,
         outcome="the same sample (agents < 1e-6 m, lanes < 1e-5 m apart)"),
    Case("av2-non-monotonic", "rows shuffled", _av2_shuffled,
         outcome="same target history/future; neighbours in (documented) file order"),
    Case("av2-focal-once", "the focal track recorded only at 'now'", _av2_focal_once,
         outcome="sample with 1 valid history step (the rest masked)"),
    Case("av2-one-agent", "only the focal track", lambda t: _av2(t, mutate=lambda c: [
        c[k].__setitem__(slice(None), c[k][:80]) for k in c]), outcome="sample with 0 neighbours",
         check=lambda s: s.num_neighbours == 0 or pytest.fail("neighbours")),
    Case("av2-no-focal", "focal_track_id names no track", lambda t: _av2(t, mutate=lambda c: c.update(
        focal_track_id=["ghost"] * len(c["timestep"]))), UnusableSampleError, r"focal track 'ghost' has no rows"),
    Case("av2-bad-lanes", "lanes with NaN / a single point", _av2_nan_lane,
         outcome="those lanes left out and counted (Av2Map.skipped_lanes = 2)"),
    Case("av2-lane-segments-null", "'lane_segments': null",
         lambda t: __import__("pns_plugin.data.vehicle.argoverse2", fromlist=["x"]).read_av2_map(
             write(t / "m.json", '{"lane_segments": null}')),
         DataFormatError, r"m\.json: 'lane_segments' is a NoneType"),
    # --- generated world, data specs, datasets ------------------------------------------------------
    Case("world-zero-scenes", "`--world-scenes 0`", lambda t: main(
        ["train", "--dataset", "world", "--world-scenes", "0", "--out", str(t / "run")]),
         check=lambda code: code == 2 or pytest.fail(code),
         match=r"^pns: error: generated world: WorldConfig\.num_scenes must be >= 1, got 0$",
         outcome="`pns: error: generated world: WorldConfig.num_scenes must be >= 1, got 0`, exit 2"),
    Case("batch-size-zero", "`--batch-size 0`", lambda t: main(
        ["train", "--dataset", "world", "--batch-size", "0", "--out", str(t / "run")]),
         check=lambda code: code == 2 or pytest.fail(code), match=r"^pns: error: batch size must be >= 1, got 0$",
         outcome="`pns: error: batch size must be >= 1, got 0`, exit 2"),
    Case("unknown-dataset-spec", "DataSpec('nope')", lambda t: __import__("pns_plugin.data.registry", fromlist=["x"])
         .DataSpec("nope"), InvalidChoiceError, r"unknown dataset 'nope'; valid datasets are: 'argoverse1'"),
    Case("model-no-adapter", "pns_plugin.attach(nn.Linear(2, 2))",
         lambda t: __import__("pns_plugin").attach(torch.nn.Linear(2, 2)), UnknownModelError,
         r"no PnS adapter claims a model of type torch\.nn\.modules\.linear\.Linear\. Registered adapters: .*gatraj"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_case(case: Case, tmp_path, capsys):
    if case.error is not None:
        with pytest.raises(case.error) as info:
            case.run(tmp_path)
        message = str(info.value)
        assert re.search(case.match, message), message
        return
    result = case.run(tmp_path)
    if case.check is not None:
        case.check(result)
    err = capsys.readouterr().err
    if isinstance(result, int) and result == 2:
        lines = [line for line in err.splitlines() if line.startswith("pns: error: ")]
        assert len(lines) == 1 and "Traceback" not in err, err
        assert re.search(case.match, lines[0]), lines[0]


# ============================================================================ nuScenes (devkit)
def _nuscenes_copy(root: Path, tmp: Path, mutate) -> Path:
    import shutil

    dst = tmp / "nus"
    shutil.copytree(root, dst)
    mutate(dst)
    return dst


def test_nuscenes_bad_tables_and_files(nuscenes_root, tmp_path):
    from pns_plugin.data.vehicle.nuscenes import MapFileError, load_nuscenes

    def load(root):
        return load_nuscenes("mini_train", root, version="v1.0-mini", progress=False)

    bad = _nuscenes_copy(nuscenes_root, tmp_path / "a", lambda d: (d / "v1.0-mini" / "sample.json").write_text("{bad"))
    with pytest.raises(DataFormatError, match=r"v1\.0-mini/sample\.json, line 1, column 2: invalid JSON"):
        load(bad)
    bad = _nuscenes_copy(nuscenes_root, tmp_path / "b", lambda d: (d / "v1.0-mini" / "ego_pose.json").unlink())
    with pytest.raises(DataRootError, match=r"ego_pose\.json missing in .*v1\.0-mini"):
        load(bad)
    bad = _nuscenes_copy(nuscenes_root, tmp_path / "c",
                         lambda d: (d / "maps" / "prediction" / "prediction_scenes.json").write_text("[1, 2"))
    with pytest.raises(DataFormatError, match=r"prediction_scenes\.json, line 1, column 6: invalid JSON"):
        load(bad)
    bad = _nuscenes_copy(nuscenes_root, tmp_path / "d",
                         lambda d: (d / "maps" / "expansion" / "boston-seaport.json").write_text("{"))
    with pytest.raises(MapFileError, match=r"boston-seaport\.json, line 1, column 2: invalid JSON"):
        load(bad)  # a setup problem: raised, never counted as a skip of every sample


def test_nuscenes_non_finite_translation_is_a_counted_skip(nuscenes_root, tmp_path):
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.data.vehicle.nuscenes import load_nuscenes

    def nan_everywhere(d):
        path = d / "v1.0-mini" / "sample_annotation.json"
        rows = json.loads(path.read_text())
        for row in rows:
            row["translation"][0] = float("nan")
        path.write_text(json.dumps(rows))

    root = _nuscenes_copy(nuscenes_root, tmp_path, nan_everywhere)
    samples, report = load_nuscenes("mini_train", root, version="v1.0-mini", progress=False, with_map=False)
    assert samples == [] and dict(report.skipped) == {"bad_translation": report.num_inputs}
    assert "has translation [nan" in report.examples["bad_translation"][0]
    spec = DataSpec("nuscenes", None, data_root=str(root), nuscenes_version="v1.0-mini", batch_size=4)
    with pytest.warns(UserWarning, match="bad_translation"), pytest.raises(EmptySplitError, match="no usable sample"):
        build_loader(spec, "mini_train", progress=False)


# ============================================================================ the pns command line
def _err_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pns: error: "), err
    return lines[0]


@pytest.mark.parametrize("argv, message", [
    (["--dataset", "nope"], r"unknown dataset 'nope'; valid datasets are: 'argoverse1', 'argoverse2', 'av2_sensor', "
                               r"'eth_ucy'"),
    (["--subset", "atlantis"], r"unknown subset 'atlantis'; valid subsets are: 'eth', 'hotel', 'zara1'"),
    (["--data-root", "/no/such/folder"], r"data root /no/such/folder \(from the data_root argument\) does not exist"),
    (["--protocol", "sgan", "--subset", "zara1", "--data-root", "{tmp}"], r"dataset folder .*eth_ucy_sgan not found"),
])
def test_train_bad_arguments_are_one_line_errors(argv, message, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["train", *argv, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert re.search(message, _err_line(capsys))
    assert not (tmp_path / "run").exists()


def _tiny_checkpoint(path: Path, model_spec: dict, state: dict) -> Path:
    data = {"dataset": "world", "subset": None, "batch_size": 4, "world": {"num_scenes": 5}}
    return save_checkpoint(path, {"model": state, "model_spec": model_spec, "data_spec": data, "epoch": 1})


def test_eval_bad_checkpoints_are_one_line_errors(tmp_path, capsys, monkeypatch):
    assert main(["eval", str(tmp_path / "missing.pt")]) == 2
    assert re.search(r"checkpoint .*missing\.pt does not exist", _err_line(capsys))
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 100)
    assert main(["eval", str(tmp_path / "junk.pt")]) == 2
    assert "junk.pt is not a pns_plugin checkpoint" in _err_line(capsys)
    spec = {"backbone": "gatraj", "kwargs": {"hidden_dim": 16, "num_modes": 4}, "pns": None}
    _tiny_checkpoint(tmp_path / "wrong.pt", spec, {"not.a.weight": torch.zeros(1)})
    assert main(["eval", str(tmp_path / "wrong.pt"), "--device", "cpu"]) == 2
    assert re.search(r"wrong\.pt: cannot rebuild its model GATraj: .*Unexpected key", _err_line(capsys))
    _tiny_checkpoint(tmp_path / "alien.pt", {"backbone": "alien", "kwargs": {}, "pns": None}, {})
    assert main(["eval", str(tmp_path / "alien.pt")]) == 2
    assert "unknown backbone 'alien'" in _err_line(capsys)
    from pns_plugin.engine import models

    monkeypatch.setitem(models.BACKBONES, "linear", "torch.nn:Linear")  # a model no adapter claims
    _tiny_checkpoint(tmp_path / "linear.pt", {"backbone": "linear", "kwargs": {"in_features": 2, "out_features": 2},
                                              "pns": {}}, {})
    assert main(["eval", str(tmp_path / "linear.pt")]) == 2
    assert "no PnS adapter claims a model of type torch.nn.modules.linear.Linear" in _err_line(capsys)


def test_resume_from_a_corrupted_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"PNSCKPT1" + b"\x00" * 60)
    before = (run / "last.pt").read_bytes()
    assert main(["train", "--dataset", "world", "--world-scenes", "4", "--out", str(run), "--resume",
                 "--no-progress", "--device", "cpu"]) == 2
    assert re.search(r"last\.pt is truncated: header says 0 bytes of payload, found 20", _err_line(capsys))
    assert (run / "last.pt").read_bytes() == before and sorted(p.name for p in run.iterdir()) == ["last.pt"]


def test_real_process_prints_one_line_and_exits_2(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "pns_plugin", "train", "--dataset", "nope", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    from pns_plugin.data.catalog import dataset_names

    assert proc.stderr.strip() == ("pns: error: unknown dataset 'nope'; valid datasets are: "
                                   + ", ".join(repr(n) for n in dataset_names()))
    assert {"argoverse1", "argoverse2", "eth_ucy", "nuscenes", "world", "world_targets"} <= set(dataset_names())


# ============================================================================ never a half-written cache
def test_failed_cache_writes_leave_nothing_behind(tmp_path, monkeypatch):
    from pns_plugin.data import cache as cache_mod
    from pns_plugin.data.vehicle import build as vehicle_build
    from pns_plugin.data.vehicle import cache as vehicle_cache

    ws = extract_windows(np.array([[10 * f, 0, f, 0] for f in range(20)], float), 10)

    def boom(fh, **arrays):
        fh.write(b"PK\x03\x04 half an npz")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        cache_mod.save_cached(tmp_path / "c" / "w.npz", "k", ws)
    assert list((tmp_path / "c").iterdir()) == []
    sample, _ = vehicle_build.build_sample(np.zeros((1, 3, 2)) + np.arange(3)[None, :, None], np.ones((1, 3), bool),
                                     np.zeros(1, np.int64), np.ones((2, 2)), np.ones(2, bool))
    with pytest.raises(OSError):
        vehicle_cache.save_samples(tmp_path / "v" / "s.npz", [sample])
    assert list((tmp_path / "v").iterdir()) == []
    # and a cache that fails to be written is a warning, not an error: the windows are still returned
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "d"))
    got, hit = cache_mod.cached_windowset(tmp_path / "d", "key", lambda: ws)
    assert got is ws and not hit and not [p for p in (tmp_path / "d").iterdir() if p.suffix == ".npz"]
