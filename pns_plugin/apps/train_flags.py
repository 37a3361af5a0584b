"""``pns train``'s flags, generated from the config fields' metadata: the parser, specs from flags, flags from specs.

Every setting ``pns train`` exposes is a field of :class:`~pns_plugin.data.spec.DataSpec`,
:class:`~pns_plugin.engine.models.BackboneOptions`, :class:`~pns_plugin.core.config.PnSConfig` or
:class:`~pns_plugin.engine.config.TrainConfig` with its flag in ``field(metadata=flag(...))``
(:func:`pns_plugin.core.flags.flag`). From those entries this module builds, in both directions:

- the parser's argument groups (:meth:`TrainFlags.add_arguments`);
- the specs from parsed flags (:meth:`TrainFlags.specs`), as ``pns train`` trains them;
- the command line from specs (:meth:`TrainFlags.argv`), and whether it rebuilds the same specs
  (:meth:`TrainFlags.equivalence`).

A new setting is therefore one field with its flag, plus its use; :data:`FLAGS` is the instance over the four
classes (a test builds one over a subclass with an extra field).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shlex
import typing
from dataclasses import dataclass
from typing import Any

from pns_plugin.core.config import PnSConfig
from pns_plugin.core.errors import ConfigError
from pns_plugin.core.flags import cli_of
from pns_plugin.data.spec import DataSpec
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.models import BACKBONES, DERIVED_KWARGS, BackboneOptions, ModelSpec

__all__ = ["Option", "TrainFlags", "FLAGS", "PNS_FORM_CHOICES", "BACKBONE_CHOICES"]

#: The backbones with a published preset (``--backbone`` also takes any registered one).
BACKBONE_CHOICES = ("gatraj", "laformer")
#: ``--pns-form`` choices.
PNS_FORM_CHOICES = ("paper", "paper_flat", "extended")


@dataclass(frozen=True)
class Option:
    """One field's flag: the field, its metadata entry, the parsed attribute's name and the value type."""

    owner: type
    name: str
    entry: dict[str, Any]
    dest: str
    base: type  # the type of one value (int, float, str, bool)
    many: bool  # a tuple field (nargs="+")
    default: Any  # the field's default

    @property
    def flag(self) -> str:
        return self.entry["flag"]

    def parser_default(self) -> Any:
        """What the parser holds when the flag is absent: ``None`` where absence means something else than the
        field's default (a preset's value, a form's value, a dict key, an ``off`` token, a tuple)."""
        if self.base is bool:
            return self.default  # absent: the field's default (a --no-x flag stores False over a True default)
        if (self.entry["preset"] or self.entry["off"] is not None or self.entry["key"] or self.many
                or self.entry["backbone_default"] or self.owner is PnSConfig or issubclass(self.owner, PnSConfig)):
            return None
        return self.default

    def word(self, value: Any) -> str:
        """One value as the command line writes it (floats by ``repr``, so they round-trip exactly)."""
        if self.base is float:
            return repr(float(value))
        if self.base is int and not isinstance(value, bool):
            return str(int(value))
        return repr(value) if isinstance(value, float) else str(value)


def _hint_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _base_type(hint: Any) -> tuple[type, bool]:
    """``(type of one value, is a tuple)`` of a field's annotation (``int | None`` -> ``int``)."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return type(typing.get_args(hint)[0]), False
    if origin in (tuple,):
        return _base_type(typing.get_args(hint)[0])[0], True
    if origin is dict:
        return int, False  # a dict field's flag sets one integer key (``--world-scenes``)
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if args and origin is not None:  # Optional / Union
        return _base_type(args[0])
    return (hint if isinstance(hint, type) else str), False


def options_of(cls: type) -> list[Option]:
    """The flagged fields of a config dataclass, in field order."""
    hints = _hint_types(cls)
    out = []
    for f in dataclasses.fields(cls):
        entry = cli_of(f)
        if entry is None:
            continue
        base, many = _base_type(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        out.append(Option(cls, f.name, dict(entry), entry["dest"] or f.name, base, many, default))
    return out


def _check_minimum(args: argparse.Namespace, opts: list[Option]) -> None:
    for o in opts:
        value = getattr(args, o.dest, None)
        if o.entry["minimum"] is not None and value is not None and value < o.entry["minimum"]:
            raise ConfigError(f"{o.flag} must be >= {o.entry['minimum']:g}, got {value}")


class TrainFlags:
    """``pns train``'s flags over four config classes (defaults: the package's own)."""

    def __init__(self, data: type = DataSpec, model: type = BackboneOptions, pns: type = PnSConfig,
                 train: type = TrainConfig) -> None:
        self.data_cls, self.model_cls, self.pns_cls, self.train_cls = data, model, pns, train
        self.data = options_of(data)
        self.model = options_of(model)
        self.pns = options_of(pns)
        self.train = options_of(train)
        flags = [o.flag for o in (*self.data, *self.model, *self.pns, *self.train) if not o.entry["shared"]]
        duplicated = sorted({f for f in flags if flags.count(f) > 1})
        if duplicated:
            raise ConfigError(f"flags declared by two config fields: {duplicated} (mark one shared=True)")

    # ------------------------------------------------------------------------------------------------ parser
    @staticmethod
    def _add(group, o: Option) -> None:
        kwargs: dict[str, Any] = {"dest": o.dest, "help": o.entry["help"], "default": o.parser_default()}
        if o.base is bool:
            kwargs["action"] = "store_false" if o.entry["negate"] else "store_true"
        else:
            kwargs["type"] = o.base
            if o.many or o.entry["nargs"]:
                kwargs["nargs"] = o.entry["nargs"] or "+"
            if o.entry["choices"] is not None:
                kwargs["choices"] = list(o.entry["choices"])
            if o.entry["metavar"]:
                kwargs["metavar"] = o.entry["metavar"]
        group.add_argument(o.flag, *o.entry["aliases"], **kwargs)

    def add_data_arguments(self, parser: argparse.ArgumentParser) -> None:
        """The data group (every :class:`DataSpec` flag but the shared ones), for any command that reads data."""
        group = parser.add_argument_group("data (DataSpec)")
        for o in self.data:
            if not o.entry["shared"]:
                self._add(group, o)

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Every ``pns train`` setting: data, model, PnS and optimisation groups."""
        self.add_data_arguments(parser)
        group = parser.add_argument_group("model")
        # the published backbones and any registered before the parser is built (an experiment's own model)
        group.add_argument("--backbone", default="gatraj", choices=list(dict.fromkeys([*BACKBONE_CHOICES, *BACKBONES])))
        group.add_argument("--pns", action=argparse.BooleanOptionalAction, default=True, help="attach PnS (default on)")
        for o in self.model:
            self._add(group, o)
        group = parser.add_argument_group("PnS (PnSConfig; a flag left out takes the form's value)")
        for o in self.pns:
            self._add(group, o)
        group.add_argument("--pns-form", default="extended", choices=list(PNS_FORM_CHOICES),
                           help="paper: Eq. 1-6 as written (PnSConfig.paper()); extended: our defaults with every "
                                "extension")
        group = parser.add_argument_group("optimisation (TrainConfig; defaults are the backbone's published preset)")
        for o in self.train:
            self._add(group, o)

    def parser(self) -> argparse.ArgumentParser:
        """A parser of ``pns train``'s settings alone (the run-folder flags ``--out`` / ``--resume`` aside)."""
        parser = argparse.ArgumentParser(prog="pns train", add_help=False)
        self.add_arguments(parser)
        parser.add_argument("--out", default=None)
        return parser

    def option_strings(self) -> set[str]:
        """Every flag of :meth:`add_arguments` (aliases included)."""
        opts = [o for o in (*self.data, *self.model, *self.pns, *self.train) if not o.entry["shared"]]
        return {s for o in opts for s in (o.flag, *o.entry["aliases"])} | {"--backbone", "--pns", "--no-pns",
                                                                             "--pns-form"}

    # ------------------------------------------------------------------------------------------------ flags -> specs
    def check(self, args: argparse.Namespace) -> None:
        """One-line errors for values below a flag's ``minimum`` (before the data layer passes them on)."""
        _check_minimum(args, [*self.data, *self.model, *self.train])

    def data_spec(self, args: argparse.Namespace, batch_size: int | None = None):
        """The ``DataSpec`` of parsed data flags; ``batch_size`` when ``--batch-size`` is absent."""
        values: dict[str, Any] = {}
        for o in self.data:
            value = getattr(args, o.dest, o.parser_default())
            if o.entry["key"]:
                values[o.name] = {} if value is None else {o.entry["key"]: value}
            elif o.entry["off"] is not None:
                if value is not None:  # absent: the dataset's own
                    values[o.name] = None if value == o.entry["off"] else value
            elif o.entry["preset"]:
                if value is None:
                    value = batch_size
                if value is not None:
                    values[o.name] = value
            else:
                values[o.name] = tuple(value) if o.many and value is not None else value
        return self.data_cls(**values)

    def _model_kwargs(self, args: argparse.Namespace, backbone: str, data) -> dict[str, Any]:
        from pns_plugin.data.registry import backbone_horizon

        obs_len, pred_len = backbone_horizon(data)
        kwargs: dict[str, Any] = {}
        for o in self.model:
            value = getattr(args, o.dest, o.parser_default())
            applies = not o.entry["backbones"] or backbone in o.entry["backbones"]
            if not applies:
                if value not in (None, False):
                    owner = "/".join(b.replace("gatraj", "GATraj").replace("laformer", "LAformer")
                                     for b in o.entry["backbones"])
                    raise ConfigError(f"{o.flag} is a {owner} option ({backbone} does not take it)")
                continue
            if value is None:
                value = o.entry["backbone_default"].get(backbone)
            if value is not None:
                kwargs[o.name] = value
        return {**kwargs, "obs_len": obs_len, "pred_len": pred_len}

    def _pns(self, args: argparse.Namespace) -> dict[str, Any] | None:
        if not getattr(args, "pns", True):
            return None
        overrides = {}
        for o in self.pns:
            value = getattr(args, o.dest, None)
            if value is None:
                continue  # the form's value
            if o.entry["unit"] == "degrees":
                value = math.radians(value)
            overrides[o.name] = value
        return self.pns_cls.from_form(getattr(args, "pns_form", "extended"), **overrides).to_dict()

    def _train(self, args: argparse.Namespace, backbone: str, batch_size: int):
        given: dict[str, Any] = {}
        for o in self.train:
            value = getattr(args, o.dest, o.parser_default())
            if o.many and value is not None:
                value = tuple(value)
            if o.entry["off"] is not None and value == o.entry["off"]:
                given[o.name] = None
            elif value is not None or not (o.entry["preset"] or o.many):
                given[o.name] = value
        # --milestones-frac replaces the preset's epoch milestones; a cosine run reads no milestones
        if "milestones_frac" in given:
            given.setdefault("milestones", ())
        elif getattr(args, "scheduler", None) == "cosine" and "milestones" not in given:
            given["milestones"] = ()
        return self.preset(backbone, **given, batch_size=batch_size)

    def preset(self, backbone: str, **overrides: Any):
        """The backbone's published :class:`TrainConfig` preset; a registered backbone without one trains with
        the :class:`TrainConfig` defaults (as the writer assumes)."""
        if backbone in BACKBONE_CHOICES:
            return self.train_cls.preset(backbone, **overrides)
        return self.train_cls(**overrides)

    def specs(self, args: argparse.Namespace):
        """``(DataSpec, ModelSpec, TrainConfig)`` of parsed ``pns train`` flags.

        Raises:
            ConfigError: a value out of range, an option of another backbone, a backbone on data it does not
                read, ``--use-map`` without a map.
        """
        self.check(args)
        backbone = getattr(args, "backbone", "gatraj")
        preset = self.preset(backbone)
        data = self.data_spec(args, batch_size=preset.batch_size)
        if backbone == "gatraj" and data.kind != "scene":
            raise ConfigError(f"GATraj runs on pedestrian scene data (eth_ucy, world), not {data.dataset}")
        if backbone == "laformer" and data.kind != "vehicle":
            raise ConfigError("LAformer runs on target-centric data (argoverse1, argoverse2, nuscenes, "
                              f"world_targets), not {data.dataset}")
        kwargs = self._model_kwargs(args, backbone, data)
        if kwargs.get("use_map") and data.map is None:
            hint = " (Argoverse 1 has no HD map here: --map osm_navmap gives its road centre lines)" \
                if data.dataset == "argoverse1" else ""
            raise ConfigError(f"--use-map needs a map, but dataset {data.dataset} has map=None{hint}")
        model = ModelSpec(backbone, kwargs, self._pns(args))
        return data, model, self._train(args, backbone, data.batch_size)

    def parse(self, argv: list[str]):
        """``(DataSpec, ModelSpec, TrainConfig)`` exactly as ``pns train <argv>`` builds them."""
        return self.specs(self.parser().parse_args([str(a) for a in argv]))

    # ------------------------------------------------------------------------------------------------ specs -> flags
    def _reads(self, o: Option, data) -> bool:
        reads = o.entry["reads"]
        return bool(reads) and (data.dataset in reads or data.kind in reads)

    @staticmethod
    def _emit(o: Option, value: Any, reference: Any, always: bool, out: list[str]) -> None:
        """Append ``o``'s words for ``value`` unless the command can leave them out (``reference``: what the flag's
        absence gives; ``always``: the field is written whatever its value)."""
        write = "always" if always else o.entry["write"]
        if write != "always" and value == reference:
            return
        if o.base is bool:
            if bool(value) != o.entry["negate"]:  # a bool flag says one value: True (store_true) or False (--no-x)
                out.append(o.flag)
            return
        if value is None:  # written as the off token where the flag's absence would mean something else
            if o.entry["off"] is not None and (not o.entry["preset"] or reference is not None):
                out += [o.flag, str(o.entry["off"])]
            return
        if o.many:
            if value:  # an empty list cannot be written (nargs="+")
                out += [o.flag, *[o.word(v) for v in value]]
            return
        if o.entry["unit"] == "degrees":
            value = round(math.degrees(value), 9)
        out += [o.flag, o.word(value)]

    def argv(self, data, spec, cfg, out: str | None = None, portable: bool = False) -> list[str]:
        """The ``pns train`` arguments that ask for ``(data, spec, cfg)`` (check with :meth:`equivalence`);
        ``portable`` leaves out ``--data-root`` (the data then comes from ``$PNS_DATA_ROOT``)."""
        words = ["--backbone", spec.backbone]
        reference = self.data_cls()
        for o in self.data:
            if o.entry["shared"] or (portable and o.name == "data_root"):
                continue
            value = getattr(data, o.name)
            if o.entry["key"]:
                value = (value or {}).get(o.entry["key"])
                self._emit(o, value, None, False, words)
                continue
            self._emit(o, value, getattr(reference, o.name), self._reads(o, data), words)
        for o in self.model:
            if o.name in spec.kwargs:
                self._emit(o, spec.kwargs[o.name], None, True, words)
        if spec.pns is None:
            words.append("--no-pns")
        else:
            config = self.pns_cls.from_dict(spec.pns)
            form = config.form
            words += ["--pns-form", form]
            form_values = self.pns_cls.from_form(form)
            for o in self.pns:
                self._emit(o, getattr(config, o.name), getattr(form_values, o.name), False, words)
        preset = self.preset(spec.backbone)
        defaults = self.train_cls()
        for o in self.train:
            reference = getattr(preset if o.entry["write"] == "preset" else defaults, o.name)
            if o.entry["write"] == "always":
                reference = getattr(preset, o.name)
            self._emit(o, getattr(cfg, o.name), reference, False, words)
        if out is not None:
            words += ["--out", str(out)]
        return words

    def command(self, data, spec, cfg, out: str | None = None, portable: bool = False) -> str:
        """``"pns train " + shlex.join(argv(...))``."""
        return "pns train " + shlex.join(self.argv(data, spec, cfg, out, portable))

    def equivalence(self, data, spec, cfg, out: str | None = None, portable: bool = False) -> dict[str, Any]:
        """``{"pns_train_command", "pns_train_equivalent", "differences"}``: the command and whether it rebuilds
        identical ``DataSpec`` / ``ModelSpec`` / ``TrainConfig`` (``differences`` names the fields that differ;
        with ``portable`` the data root is left out of the command and of the comparison)."""
        argv = self.argv(data, spec, cfg, out, portable)
        command = "pns train " + shlex.join(argv)
        try:
            d2, s2, c2 = self.parse(argv)
        except SystemExit as exc:
            return {"pns_train_command": command, "pns_train_equivalent": False,
                    "differences": [f"pns train rejects the command (exit {exc.code})"]}
        except ConfigError as exc:
            return {"pns_train_command": command, "pns_train_equivalent": False,
                    "differences": [f"pns train rejects the command: {exc}"]}
        mine = data.to_dict()
        if portable:
            mine["data_root"] = None
        diffs = (_differences(mine, d2.to_dict(), "DataSpec")
                 + _differences(spec.to_dict()["kwargs"], s2.kwargs, "ModelSpec.kwargs")
                 + _differences(spec.pns or {}, s2.pns or {}, "ModelSpec.pns")
                 + _differences(cfg.to_dict(), c2.to_dict(), "TrainConfig"))
        if spec.backbone != s2.backbone or (spec.pns is None) != (s2.pns is None):
            diffs.append(f"ModelSpec: run {spec.label}, pns train gives {s2.label}")
        return {"pns_train_command": command, "pns_train_equivalent": not diffs, "differences": diffs}


def _differences(a: dict, b: dict, prefix: str) -> list[str]:
    return [f"{prefix}.{k}: run {a.get(k)!r}, pns train gives {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


#: The flags of this package's configs.
FLAGS = TrainFlags()

# ``obs_len`` / ``pred_len`` are never flags (they follow the data).
assert not set(DERIVED_KWARGS) & {o.name for o in FLAGS.model}
