"""The PnS change per predecessor stratum (pns_plugin.apps.strata): pairing, hand-worked changes, the bootstrap."""

from __future__ import annotations

import json

import pytest

from pns_plugin.apps import strata
from pns_plugin.core.errors import InputError


def _rows(values, flags):
    return [{"sample_id": f"s{i}", "agent_id": 0, "minADE_10": v, "has_predecessor": f}
            for i, (v, f) in enumerate(zip(values, flags))]


def test_changes_per_stratum_are_the_hand_worked_ones():
    flags = [True, True, False, False, None]
    base = _rows([1.0, 3.0, 2.0, 2.0, 5.0], flags)
    treat = _rows([1.0, 2.0, 2.0, 3.0, 5.0], flags)
    out = strata.paired_strata(base, treat, "minADE_10", resamples=500, seed=1)
    s = out["strata"]
    # all: (13 - 13) / 13 = 0 %; with: (1.5 - 2.0) / 2.0 = -25 %; without: (2.5 - 2.0) / 2.0 = +25 %
    assert s["all targets"]["change"] == pytest.approx(0.0) and s["all targets"]["n"] == 5
    assert s["with a predecessor"]["change"] == pytest.approx(-25.0)
    assert s["without a predecessor"]["change"] == pytest.approx(25.0)
    assert out["difference"]["change"] == pytest.approx(-50.0) and out["unknown_stratum"] == 1
    lo, hi = s["with a predecessor"]["ci95"]
    assert -50.0 <= lo <= -25.0 <= hi <= 0.0  # resampling {(1, 1), (3, 2)}: changes -33.3, -25, 0 only
    assert strata.paired_strata(base, treat, "minADE_10", resamples=500, seed=1) == out  # deterministic


def test_targets_must_pair_and_agree_on_their_stratum():
    base = _rows([1.0, 2.0], [True, False])
    with pytest.raises(InputError, match="hold different targets"):
        strata.paired_strata(base, base[:1], "minADE_10")
    with pytest.raises(InputError, match="has_predecessor is True in baseline but False in treatment"):
        strata.paired_strata(base, _rows([1.0, 2.0], [False, False]), "minADE_10")
    with pytest.raises(InputError, match="no minFDE_3"):
        strata.paired_strata(base, base, "minFDE_3")


def test_the_command_reads_jsonl_and_csv_and_fails_in_one_line(tmp_path, capsys):
    flags = [True, False, True, False]
    a, b = tmp_path / "a.jsonl", tmp_path / "b.csv"
    a.write_text("".join(json.dumps(r) + "\n" for r in _rows([1.0, 2.0, 3.0, 4.0], flags)))
    b.write_text("sample_id,agent_id,minADE_10,has_predecessor\n" +
                 "".join(f"s{i},0,{v},{f}\n" for i, (v, f) in enumerate(zip([1.0, 2.0, 1.5, 4.0], flags))))
    assert strata.main([str(a), str(b), "--out", str(tmp_path / "r.json")]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["strata"]["with a predecessor"]["change"] == pytest.approx(100 * (1.25 - 2.0) / 2.0)
    assert "with − without" in capsys.readouterr().out
    (tmp_path / "bad.jsonl").write_text('{"sample_id": "s0"}\nnot json\n')
    assert strata.main([str(tmp_path / "bad.jsonl"), str(b)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pns: error:") and "line 2" in err[0]
