"""One place per flag: ``pns train``'s parser and command writer come from the config fields' metadata, in both
directions, and every committed run record's command rebuilds its own specs."""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path

import pytest

from pns_plugin.apps.train_flags import FLAGS, TrainFlags
from pns_plugin.core.flags import flag
from pns_plugin.data.spec import DataSpec
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.models import ModelSpec

REPO = Path(__file__).resolve().parents[1]
RECORDS = sorted((REPO / "reproductions" / "results" / "runs").glob("*.json"))
_WHERE = ("--data-root", "--out")


def _without_where(argv: list[str]) -> list[str]:
    """``argv`` without the flags that say where a machine keeps things (and their values)."""
    out, skip = [], False
    for word in argv:
        if skip:
            skip = False
        elif word in _WHERE:
            skip = True
        else:
            out.append(word)
    return out


def test_every_committed_record_command_rebuilds_its_stored_specs():
    assert len(RECORDS) >= 160
    for path in RECORDS:
        record = json.loads(path.read_text())
        argv = shlex.split(record["pns_train"]["pns_train_command"])
        assert argv[:2] == ["pns", "train"], path.name
        data, spec, cfg = FLAGS.parse(argv[2:])
        assert {**data.to_dict(), "data_root": None} == {**record["data_spec"], "data_root": None}, path.name
        assert spec.to_dict() == record["model_spec"], path.name
        assert cfg.to_dict() == record["train_config"], path.name


def test_the_writer_gives_every_committed_record_its_own_command():
    """From the stored specs, the generated writer writes the record's command word for word (but where it ran)."""
    for path in RECORDS:
        record = json.loads(path.read_text())
        data = DataSpec.from_dict(record["data_spec"])
        spec, cfg = ModelSpec.from_dict(record["model_spec"]), TrainConfig.from_dict(record["train_config"])
        written = FLAGS.argv(data, spec, cfg, out="runs/x", portable=True)
        assert written == _without_where(shlex.split(record["pns_train"]["pns_train_command"])[2:]) + ["--out",
                                                                                                      "runs/x"]
        assert FLAGS.equivalence(data, spec, cfg, portable=True)["pns_train_equivalent"], path.name


@dataclasses.dataclass
class _MoreTraining(TrainConfig):
    """TrainConfig with one more setting, declared the one way a setting is declared."""

    label_smoothing: float = dataclasses.field(default=0.0, metadata=flag(
        "--label-smoothing", "smooth the mode-classification targets by this much"))


def test_a_new_field_is_a_flag_in_help_in_specs_and_in_written_commands():
    flags = TrainFlags(train=_MoreTraining)
    help_text = flags.parser().format_help()
    assert "--label-smoothing" in help_text and "smooth the mode-classification targets" in help_text
    data, spec, cfg = flags.parse(["--dataset", "world", "--label-smoothing", "0.1", "--epochs", "3"])
    assert isinstance(cfg, _MoreTraining) and cfg.label_smoothing == 0.1 and cfg.epochs == 3
    words = flags.argv(data, spec, cfg, out="runs/x")
    assert words[words.index("--label-smoothing") + 1] == "0.1"
    assert flags.equivalence(data, spec, cfg)["pns_train_equivalent"]
    _, _, default = flags.parse(["--dataset", "world"])
    assert default.label_smoothing == 0.0 and "--label-smoothing" not in flags.argv(data, spec, default)
    assert "--label-smoothing" not in FLAGS.option_strings()  # the package's own flags are unchanged


def test_an_absent_switch_keeps_the_field_default_and_the_switch_flips_it():
    """Each on/off flag, by hand: ``--no-progress`` turns TrainConfig's default True off, ``--compile`` turns its
    default False on; absent, both keep the dataclass's value (a bar is drawn unless asked not to, as before)."""
    assert TrainConfig().progress is True and TrainConfig().compile is False
    _, _, cfg = FLAGS.parse(["--dataset", "world"])
    assert (cfg.progress, cfg.compile) == (True, False)
    _, _, cfg = FLAGS.parse(["--dataset", "world", "--no-progress", "--compile"])
    assert (cfg.progress, cfg.compile) == (False, True)
    _, spec, _ = FLAGS.parse(["--dataset", "world"])
    assert not spec.kwargs.get("published_attention", False) and not spec.kwargs.get("refinement", False)
    assert "--no-progress" not in FLAGS.argv(*FLAGS.parse(["--dataset", "world"]))


def test_flags_of_pns_train_are_the_generated_ones():
    """``pns train --help`` lists every generated flag (no hand-written copy beside them)."""
    from pns_plugin.apps.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["train", "--dataset", "world", "--lam", "0.25", "--fov-deg", "180", "--clip", "0"])
    from pns_plugin.apps.cli import train_specs

    data, spec, cfg = train_specs(args)
    assert spec.pns["loss_weight"] == 0.25 and spec.pns["field_of_view"] == pytest.approx(3.141592653589793)
    assert cfg.clip is None and data.dataset == "world"
    assert FLAGS.parse(["--dataset", "world", "--loss-weight", "0.25"])[1].pns["loss_weight"] == 0.25  # alias
    words = FLAGS.argv(data, spec, cfg)
    assert words[words.index("--fov-deg") + 1] == "180.0" and words[words.index("--clip") + 1] == "0"


def test_an_option_of_another_backbone_and_a_value_below_its_minimum_are_one_line_errors():
    from pns_plugin.core.errors import ConfigError

    with pytest.raises(ConfigError, match="--loss-reduction is a GATraj option"):
        FLAGS.parse(["--backbone", "laformer", "--dataset", "world_targets", "--loss-reduction", "official"])
    with pytest.raises(ConfigError, match="--limit must be >= 1, got 0"):
        FLAGS.parse(["--backbone", "laformer", "--dataset", "argoverse1", "--limit", "0"])


def test_nothing_reads_argparse_internals():
    for folder in ("pns_plugin", "reproductions", "benchmarks"):
        for path in (REPO / folder).rglob("*.py"):
            text = path.read_text()
            for internal in ("_group_actions", "._actions", "._subparsers", "_option_string_actions"):
                assert internal not in text, f"{path.relative_to(REPO)} reads argparse's {internal}"


def test_packed_encoder_attention_is_one_field_plus_its_use():
    """Issue 38's opt-in field got its flag by one field edit: parsed into the PnS spec, written back only when on,
    and kept out of the spec's dict (so out of every run key) while off."""
    data, spec, cfg = FLAGS.parse(["--dataset", "world", "--pns-form", "paper", "--packed-encoder-attention"])
    assert spec.pns["packed_encoder_attention"] is True and spec.pns["encoder"] == "own"
    assert "--packed-encoder-attention" in FLAGS.argv(data, spec, cfg)
    data, spec, cfg = FLAGS.parse(["--dataset", "world", "--pns-form", "paper"])
    assert "packed_encoder_attention" not in spec.pns  # the spec (and so the run key) as before the field existed
    assert "--packed-encoder-attention" not in FLAGS.argv(data, spec, cfg)
