"""python -m pns_plugin.apps.xk_share: the share of a PnS effect X^K carries, against hand-worked numbers."""

from __future__ import annotations

import json
import math

import pytest

from pns_plugin.apps import xk_share as xs
from pns_plugin.core.errors import InputError


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def _interventions(tmp_path, name, trained, mean, shuffle):
    rows = [{"row": "as trained", "intervention": None, "metrics": {"minFDE_20": trained}},
            {"row": "X^K shuffled across successors", "intervention": "shuffle", "metrics": {"minFDE_20": shuffle}},
            {"row": "X^K replaced by its batch mean", "intervention": "mean", "metrics": {"minFDE_20": mean}}]
    return _write(tmp_path, name, {"rows": rows})


def test_share_by_hand(tmp_path):
    # baseline 1.0 each seed; PnS 0.80, 0.90, 0.85 (effects -20, -10, -15 %); the mean row 0.90, 0.95, 0.95
    # (X^K costs +10, +5, +10 % of the baseline): of the mean effect -15 %, X^K carries 25/3 % -> a share of 5/9.
    bases = [_write(tmp_path, f"b{i}.json", {"eval": {"minFDE_20": 1.0}}) for i in range(3)]
    ivs = [_interventions(tmp_path, "i0.json", 0.80, 0.90, 1.00),
           _interventions(tmp_path, "i1.json", 0.90, 0.95, 0.90),
           _interventions(tmp_path, "i2.json", 0.85, 0.95, 0.88)]
    out = xs.xk_share(bases, ivs, ["minFDE_20"], label="toy")
    e = out["metrics"]["minFDE_20"]
    assert [round(s["effect"], 9) for s in e["per_seed"]] == [-20.0, -10.0, -15.0]
    assert [round(s["x"], 9) for s in e["per_seed"]] == [10.0, 5.0, 10.0]
    assert [round(s["residual"], 9) for s in e["per_seed"]] == [-10.0, -5.0, -5.0]
    assert e["effect"]["mean"] == pytest.approx(-15.0)
    # t interval by hand: sd of (-20, -10, -15) is 5, t_{0.975, 2} = 4.302652729911275
    half = 4.302652729911275 * 5.0 / math.sqrt(3)
    assert e["effect"]["ci95"] == pytest.approx([-15.0 - half, -15.0 + half])
    assert e["share"] == pytest.approx((25.0 / 3.0) / 15.0)
    assert [round(s["x_shuffle"], 9) for s in e["per_seed"]] == [20.0, 0.0, 3.0]
    assert "| minFDE_20 | -15.0 %" in xs.format_xk_share(out)


def test_no_effect_no_share(tmp_path):
    bases = [_write(tmp_path, f"b{i}.json", {"metrics": {"minFDE_20": 1.0}}) for i in range(3)]
    ivs = [_interventions(tmp_path, f"i{i}.json", t, 1.0, 1.0) for i, t in enumerate((0.9, 1.1, 1.0))]
    e = xs.xk_share(bases, ivs, ["minFDE_20"])["metrics"]["minFDE_20"]
    assert e["share"] is None and "covers 0" in e["share_why"]


def test_errors_name_the_file(tmp_path):
    base = _write(tmp_path, "b.json", {"eval": {"minFDE_20": 1.0}})
    bad = _write(tmp_path, "bad.json", {"rows": [{"intervention": None, "metrics": {"minFDE_20": 1.0}}]})
    with pytest.raises(InputError, match="bad.json.*'mean'"):
        xs.xk_share([base] * 3, [bad] * 3, ["minFDE_20"])
    iv = _interventions(tmp_path, "i.json", 0.9, 1.0, 1.0)
    with pytest.raises(InputError, match="one of each per seed"):
        xs.xk_share([base] * 2, [iv] * 3, ["minFDE_20"])
    with pytest.raises(InputError, match="b.json.*no metric 'minADE_10'"):
        xs.xk_share([base] * 3, [iv] * 3, ["minADE_10"])
    nan = _write(tmp_path, "nan.json", {"eval": {"minFDE_20": float("nan")}})
    with pytest.raises(InputError, match="nan.json.*finite"):
        xs.xk_share([nan] * 3, [iv] * 3, ["minFDE_20"])
    with pytest.raises(InputError, match="3 paired seeds"):
        xs.xk_share([base] * 2, [iv] * 2, ["minFDE_20"])
    assert xs.main(["--baseline", str(base), "--interventions", str(bad)]) == 2
