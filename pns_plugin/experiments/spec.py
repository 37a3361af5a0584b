"""An experiment as data: a TOML file naming the data, the arms, seeds, recipes, K and the effects to measure.

A spec is read with :func:`load` (``tomllib`` on Python >= 3.11, ``tomli`` below) into an :class:`Experiment`;
every error names the file and the key (``spec.toml: arms[1].pns.loss_weight: expected a number``). The keys::

    extends = "base.toml"          # optional: a spec this one refines (tables merged key by key, arrays replaced)

    [experiment]
    name = "world_pns"             # results file stem (default: the file's stem)
    title = "..."                  # the report's heading
    seeds = [0, 1, 2]              # paired seeds (>= 3 for a CI)
    ks = [20, 1]                   # K values every run is evaluated at
    rule = "per_agent"             # best-of-K rule; split = "test": the evaluated split
    code = ["my_package"]          # modules whose sources join the run key's code version (your own model)
    hooks = "pkg.module:Hooks"     # optional Python hooks for bespoke report parts
    options = { backbone = "gatraj", dataset = "world", world_scenes = 40 }   # pns train options of every run

    [recipes.default]              # named budgets: epochs, max_steps_per_epoch, batch_size, limit, options
    epochs = 2

    [[arms]]                       # the compared configurations (rows)
    name = "GATraj"
    pns = false                    # no PnS; or a table of PnSConfig overrides ({} = the form's defaults)
    [[arms]]
    name = "GATraj+PnS"
    pns = {}
    forms = ["extended"]           # PnS forms: the first keeps the name, the others get " [<form>]"

    [[effects]]
    baseline = "GATraj"
    treatment = "GATraj+PnS"
    metrics = ["minADE_20", "minFDE_20"]
    expected = "decrease"          # or paper = -5.1 (the paper's change, percent); margin = 3.0

Options are ``pns train`` settings by their parsed names (``pns train --world-scenes 40`` is
``world_scenes = 40``; :data:`pns_plugin.apps.train_flags.FLAGS`), so every run is one ``pns train`` command.
Blocks (``[[blocks]]``: data groups such as held-out ETH/UCY subsets, each with its own options, a row-label
format and string variables its arms use), model variants (``[[models]]``) and the report's texts are described on
:class:`Block`, :class:`ModelVariant` and :class:`Experiment`.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError

__all__ = ["SpecError", "Arm", "Block", "EffectSpec", "ModelVariant", "Recipe", "Experiment", "load", "option_names"]

#: Option names that are not ``pns train`` flags but the runner's own.
RUNNER_OPTIONS = ("pns_form", "pns", "backbone")


class SpecError(ConfigError):
    """A spec file that cannot be read as an experiment (the message names the file and the key)."""


def _toml(path: Path) -> dict[str, Any]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise SpecError(f"{path}: cannot read the experiment spec: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from exc


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _read(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise SpecError(f"{path}: 'extends' forms a cycle ({' -> '.join(p.name for p in (*seen, path))})")
    raw = _toml(path)
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str):
        raise SpecError(f"{path}: extends: expected the path of a spec file, got {parent!r}")
    return _merge(_read(path.parent / parent, (*seen, path)), raw)


def option_names() -> set[str]:
    """Every option a spec may set: the parsed names of ``pns train``'s flags and the runner's own."""
    import argparse

    from pns_plugin.apps.train_flags import FLAGS

    parser = argparse.ArgumentParser(add_help=False)
    FLAGS.add_arguments(parser)
    return set(vars(parser.parse_args([]))) | set(RUNNER_OPTIONS)


class _Reader:
    """Typed access to one table of a spec, naming the file and the key in every error."""

    def __init__(self, path: Path, where: str, table: Any) -> None:
        if not isinstance(table, dict):
            raise SpecError(f"{path}: {where}: expected a table, got {type(table).__name__}")
        self.path, self.where, self.table, self.used = path, where, table, set()

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def get(self, key: str, kind: type | tuple, default: Any = None, required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.table:
            if required:
                raise SpecError(f"{self.path}: {self._name(key)}: required")
            return default
        value = self.table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        ok = any(isinstance(value, k) and not (k in (int, float) and isinstance(value, bool)) for k in kinds)
        if not ok:
            names = " or ".join({int: "an integer", float: "a number", str: "a string", list: "an array",
                                 dict: "a table", bool: "true or false"}.get(k, k.__name__) for k in kinds)
            raise SpecError(f"{self.path}: {self._name(key)}: expected {names}, got {value!r}")
        return value

    def strings(self, key: str, default: tuple = ()) -> tuple[str, ...]:
        value = self.get(key, (list, str), list(default))
        value = [value] if isinstance(value, str) else value
        if not all(isinstance(v, str) for v in value):
            raise SpecError(f"{self.path}: {self._name(key)}: expected strings, got {value!r}")
        return tuple(value)

    def ints(self, key: str, default: tuple = ()) -> tuple[int, ...]:
        value = self.get(key, list, list(default))
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise SpecError(f"{self.path}: {self._name(key)}: expected integers, got {value!r}")
        return tuple(value)

    def sub(self, key: str) -> _Reader:
        return _Reader(self.path, self._name(key), self.get(key, dict, {}))

    def items(self, key: str) -> list[_Reader]:
        value = self.get(key, list, [])
        return [_Reader(self.path, f"{self._name(key)}[{i}]", v) for i, v in enumerate(value)]

    def done(self, allowed_extra: tuple[str, ...] = ()) -> None:
        unknown = sorted(set(self.table) - self.used - set(allowed_extra))
        if unknown:
            raise SpecError(f"{self.path}: {self._name(unknown[0])}: unknown key (known: "
                            f"{', '.join(sorted(self.used | set(allowed_extra)))})")


def _options(r: _Reader, key: str, known: set[str]) -> dict[str, Any]:
    options = dict(r.get(key, dict, {}))
    for name in options:
        if name not in known:
            raise SpecError(f"{r.path}: {r._name(key)}.{name}: not a pns train option (options are pns train's "
                            "flags by their parsed names, e.g. world_scenes for --world-scenes)")
    return options


@dataclass(frozen=True)
class Arm:
    """One compared configuration: ``name`` (the row label; may use its block's variables), the paper row it
    stands for, ``options`` over the experiment's, ``pns`` (``None``: no PnS; a dict: ``PnSConfig`` overrides),
    the PnS ``forms`` it runs in, ``tags`` (a runner parameter may select them, e.g. ``map``), and a derived
    ``improvement`` row ``(baseline arm, treatment arm)`` instead of a trained one."""

    name: str
    paper_row: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    pns: dict[str, Any] | None = None
    forms: tuple[str, ...] = ("extended",)
    tags: tuple[str, ...] = ()
    note: str = ""
    card: dict[str, Any] = field(default_factory=dict)
    optional: bool = False
    improvement: tuple[str, str] | None = None


@dataclass(frozen=True)
class Block:
    """A data group the arms are crossed with: its ``options``, ``vars`` (strings the arms' and effects' texts use
    as ``{name}``), the row ``label`` format (``"{arm}"``, ``"{arm} [{block}]"``, ``"{prefix}{arm}"``), a
    ``metric_prefix`` (``"{block}:"`` names Table 1's metrics ``hotel:minADE_20``), its evaluated ``split``,
    budget overrides per recipe, whether it is selected by default, the arms it runs (``()``: all) and options of
    its arms by tag (``{map = {map = "osm_navmap"}}``)."""

    name: str
    title: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    vars: dict[str, str] = field(default_factory=dict)
    label: str = "{arm}"
    metric_prefix: str = ""
    split: str | None = None
    recipes: dict[str, dict[str, Any]] = field(default_factory=dict)
    default: bool = True
    info: dict[str, Any] = field(default_factory=dict)
    arms: tuple[str, ...] = ()
    tag_options: dict[str, dict[str, Any]] = field(default_factory=dict)

    def text(self, template: str | None, **extra: str) -> str | None:
        """``template`` with this block's variables (``""`` reads as ``None``)."""
        if template is None:
            return None
        out = template.format(block=self.name, **{**self.vars, **extra})
        return out or None


@dataclass(frozen=True)
class EffectSpec:
    """A paired comparison: ``treatment`` arm vs ``baseline`` arm on each of ``metrics``; its direction is the
    ``paper``'s change (percent), else ``expected``; ``margin``: the equivalence margin of a no-change row."""

    comparison: str
    baseline: str
    treatment: str
    metrics: tuple[str, ...]
    expected: str | None = None
    paper: float | None = None
    margin: float | None = None
    split: str | None = None


@dataclass(frozen=True)
class ModelVariant:
    """A model trained per arm: ``options`` over the arm's (``num_modes = 5``), ``when`` (a runner mode that turns
    it on, e.g. ``"separate"``; ``None``: always), the K it is evaluated at, the metric suffixes it contributes
    (``["_5", "_1"]``; ``[]``: all) and ``options_if``: ``[(match, set), ...]`` options set when the arm's options
    match (``use_map = true`` -> ``lane_top_k = 4``)."""

    name: str = "model"
    options: dict[str, Any] = field(default_factory=dict)
    when: str | None = None
    ks: tuple[int, ...] = ()
    keep: tuple[str, ...] = ()
    options_if: tuple[tuple[dict[str, Any], dict[str, Any]], ...] = ()


@dataclass(frozen=True)
class Recipe:
    """A named budget: its label in the report, epochs, steps per epoch, batch size, vehicle sequence limit, and
    further options (a schedule), with the setup / card texts it adds."""

    name: str
    label: str
    epochs: int
    max_steps_per_epoch: int | None = None
    batch_size: int = 16
    limit: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    setup: dict[str, Any] = field(default_factory=dict)
    card: dict[str, Any] = field(default_factory=dict)
    options_if: tuple[tuple[dict[str, Any], dict[str, Any]], ...] = ()


@dataclass(frozen=True)
class Experiment:
    """A whole spec (see the module docstring); ``texts`` holds the report's prose (``ours``, ``notes`` ...) and
    ``extra`` every other top-level table (read by hooks: a paper table's numbers, dataset descriptions)."""

    path: Path
    name: str
    title: str
    table: int | str | None
    description: str
    seeds: tuple[int, ...]
    ks: tuple[int, ...]
    rule: str
    split: str
    options: dict[str, Any]
    recipes: dict[str, Recipe]
    models: tuple[ModelVariant, ...]
    blocks: tuple[Block, ...]
    arms: tuple[Arm, ...]
    effects: tuple[EffectSpec, ...]
    metrics: tuple[str, ...]
    code: tuple[str, ...]
    hooks: str | None
    texts: dict[str, Any]
    check_only: dict[str, str]
    extra: dict[str, Any]
    options_if: tuple[tuple[dict[str, Any], dict[str, Any]], ...] = ()

    def arm(self, name: str) -> Arm:
        for arm in self.arms:
            if arm.name == name:
                return arm
        raise SpecError(f"{self.path}: no arm named {name!r} (arms: {', '.join(a.name for a in self.arms)})")


_EXPECTED = ("decrease", "increase", "no change")
_FORMS = ("paper", "paper_flat", "extended")


def _options_if(r: _Reader, known: set[str]) -> tuple[tuple[dict[str, Any], dict[str, Any]], ...]:
    """``options_if = [{ if = {...}, set = {...} }, ...]``: options set where the run's options match."""
    out = []
    for c in r.items("options_if"):
        out.append((_options(c, "if", known), _options(c, "set", known)))
        c.done()
    return tuple(out)


def _recipe(r: _Reader, name: str, known: set[str]) -> Recipe:
    steps = r.get("max_steps_per_epoch", int)
    recipe = Recipe(name, r.get("label", str, name), r.get("epochs", int, required=True), steps,
                    r.get("batch_size", int, 16), r.get("limit", int), _options(r, "options", known),
                    dict(r.get("setup", dict, {})), dict(r.get("card", dict, {})), _options_if(r, known))
    r.done()
    if recipe.epochs < 1 or recipe.batch_size < 1:
        raise SpecError(f"{r.path}: {r.where}: epochs and batch_size must be >= 1")
    return recipe


def load(path: str | Path) -> Experiment:
    """The experiment of the spec file at ``path`` (see the module docstring).

    Raises:
        SpecError: a file that is missing or not TOML, a key of the wrong type or unknown, an option that is no
            ``pns train`` flag, an effect naming an arm that does not exist.
    """
    path = Path(path)
    raw = _read(path)
    known = option_names()
    from pns_plugin.apps.train_flags import FLAGS

    pns_known = {o.dest for o in FLAGS.pns}
    top = _Reader(path, "", raw)
    e = top.sub("experiment")
    recipes = {name: _recipe(_Reader(path, f"recipes.{name}", table), name, known)
               for name, table in top.get("recipes", dict, {}).items()}
    models = []
    for m in top.items("models"):
        models.append(ModelVariant(m.get("name", str, "model"), _options(m, "options", known), m.get("when", str),
                                   m.ints("ks"), m.strings("keep"), _options_if(m, known)))
        m.done()
    blocks = []
    for b in top.items("blocks"):
        blocks.append(Block(b.get("name", str, required=True), b.get("title", str, ""), _options(b, "options", known),
                            {k: str(v) for k, v in b.get("vars", dict, {}).items()}, b.get("label", str, "{arm}"),
                            b.get("metric_prefix", str, ""), b.get("split", str),
                            dict(b.get("recipes", dict, {})), b.get("default", bool, True),
                            dict(b.get("info", dict, {})), b.strings("arms"),
                            {tag: _options(b.sub("tag_options"), tag, known)
                             for tag in b.get("tag_options", dict, {})}))
        b.done()
    arms = []
    for a in top.items("arms"):
        pns = a.get("pns", (bool, dict), False)
        if pns is True:
            pns = {}
        if isinstance(pns, dict):
            pns = _options(a, "pns", pns_known)
        forms = a.strings("forms", ("extended",))
        bad = [f for f in forms if f not in _FORMS]
        if bad:
            raise SpecError(f"{path}: {a.where}.forms: {bad[0]!r} is not a PnS form ({', '.join(_FORMS)})")
        improvement = a.get("improvement", dict)
        if improvement is not None:
            improvement = (str(improvement.get("baseline", "")), str(improvement.get("treatment", "")))
        arms.append(Arm(a.get("name", str, required=True), a.get("paper_row", str), _options(a, "options", known),
                        None if pns is False else dict(pns), forms, a.strings("tags"), a.get("note", str, ""),
                        dict(a.get("card", dict, {})), a.get("optional", bool, False), improvement))
        a.done()
    if not arms:
        raise SpecError(f"{path}: arms: an experiment needs at least one arm")
    names = [a.name for a in arms]
    effects = []
    for f in top.items("effects"):
        expected = f.get("expected", str)
        if expected not in (None, *_EXPECTED) and "{" not in expected:
            raise SpecError(f"{path}: {f.where}.expected: expected one of {_EXPECTED}, got {expected!r}")
        spec = EffectSpec(f.get("comparison", str, ""), f.get("baseline", str, required=True),
                          f.get("treatment", str, required=True), f.strings("metrics"), expected,
                          f.get("paper", (int, float)), f.get("margin", (int, float)), f.get("split", str))
        for role in ("baseline", "treatment"):
            arm = getattr(spec, role)
            if "{" not in arm and arm not in names:
                raise SpecError(f"{path}: {f.where}.{role}: no arm named {arm!r} (arms: {', '.join(names)})")
        if not spec.metrics:
            raise SpecError(f"{path}: {f.where}.metrics: at least one metric")
        effects.append(spec if spec.comparison else replace(spec, comparison=f"{spec.treatment} vs {spec.baseline}"))
        f.done()
    for arm in arms:
        if arm.improvement and not all(n in names for n in arm.improvement):
            raise SpecError(f"{path}: arm {arm.name!r}: improvement names an arm that does not exist")
    seeds = e.ints("seeds", (0,))
    exp = Experiment(
        path=path, name=e.get("name", str, path.stem), title=e.get("title", str, path.stem),
        table=e.get("table", (int, str)), description=e.get("description", str, ""), seeds=seeds,
        ks=e.ints("ks", ()), rule=e.get("rule", str, "per_agent"), split=e.get("split", str, "test"),
        options=_options(e, "options", known), recipes=recipes, models=tuple(models) or (ModelVariant(),),
        blocks=tuple(blocks) or (Block(""),), arms=tuple(arms), effects=tuple(effects),
        metrics=e.strings("metrics"), code=e.strings("code"), hooks=e.get("hooks", str),
        texts=dict(e.get("texts", dict, {})), check_only=dict(e.get("check_only", dict, {})),
        extra={k: v for k, v in raw.items() if k not in ("experiment", "recipes", "models", "blocks", "arms",
                                                       "effects")}, options_if=_options_if(e, known))
    e.done()
    if not exp.ks:
        raise SpecError(f"{path}: experiment.ks: the K values every run is evaluated at (e.g. [20, 1])")
    return exp
