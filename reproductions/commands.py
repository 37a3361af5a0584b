"""Every reproduction row is a ``pns train`` run: its specs are built from a ``pns train`` command line.

:func:`build_specs` turns ``pns train`` arguments into ``(DataSpec, ModelSpec, TrainConfig)`` through
the CLI's own parser and spec builder (``pns_plugin.apps.cli.build_parser`` and ``_specs``), then
applies the settings the CLI cannot express yet (each one recorded). :func:`train_command` goes the
other way — from specs to the full ``pns train ...`` command — and :func:`equivalence` checks that the
command rebuilds identical specs; its answer is stored on every run's card.
"""

from __future__ import annotations

import shlex
from dataclasses import replace
from typing import Any

__all__ = ["train_options", "specs_from_command", "build_specs", "train_command", "equivalence", "eval_command"]

def train_options() -> set[str]:
    """Every option string ``pns train``'s settings parser accepts."""
    from pns_plugin.apps.train_flags import FLAGS

    return FLAGS.option_strings()


def specs_from_command(argv: list[str]):
    """``(DataSpec, ModelSpec, TrainConfig)`` exactly as ``pns train <argv>`` builds them."""
    from pns_plugin.apps.train_flags import FLAGS

    return FLAGS.parse(argv)


def build_specs(argv: list[str], model_kwargs: dict[str, Any] | None = None, pns=None, data_fields=None):
    """Specs of ``pns train <argv>`` with the settings the CLI lacks applied on top.

    Args:
        argv: ``pns train`` arguments (without ``train``).
        model_kwargs: backbone kwargs to set after the CLI (used only for flags this checkout's CLI lacks).
        pns: a ``PnSConfig`` replacing the CLI's one (used only when the CLI cannot express it).
        data_fields: ``DataSpec`` fields to set after the CLI (idem).

    Returns:
        ``(data, model_spec, train_cfg)``.
    """
    from pns_plugin.apps.train_flags import FLAGS
    from pns_plugin.engine.models import ModelSpec

    options = {o.flag for o in FLAGS.model} | {"--pns-form"}
    argv = [str(a) for a in argv]
    extra = dict(model_kwargs or {})
    for name in list(extra):
        flag = "--" + name.replace("_", "-")
        if flag in options:
            value = extra.pop(name)
            if isinstance(value, bool):
                argv += [flag] if value else []
            else:
                argv += [flag, str(value)]
    form = getattr(pns, "form", None) if pns is not None else None
    if form is not None and "--pns-form" in options and "--pns-form" not in argv:
        argv += ["--pns-form", form]
    data, spec, cfg = specs_from_command(argv)
    if data_fields:
        data = replace(data, **data_fields)
    if extra or (pns is not None and spec.pns != pns.to_dict()):
        spec = ModelSpec(spec.backbone, {**spec.kwargs, **extra}, pns.to_dict() if pns is not None else spec.pns)
    return data, spec, cfg


def train_command(data, spec, cfg, out: str | None = None) -> list[str]:
    """The ``pns train`` arguments that ask for ``(data, spec, cfg)`` (check with :func:`equivalence`)."""
    from pns_plugin.apps.train_flags import FLAGS

    return FLAGS.argv(data, spec, cfg, out)


def equivalence(data, spec, cfg, out: str | None = None) -> dict[str, Any]:
    """``{"pns_train_command", "pns_train_equivalent", "differences"}`` (see ``TrainFlags.equivalence``)."""
    from pns_plugin.apps.train_flags import FLAGS

    return FLAGS.equivalence(data, spec, cfg, out)


def eval_command(run_dir: str, split: str, ks: tuple[int, ...], rule: str, checkpoint: str = "last.pt") -> str:
    """The ``pns eval`` command that re-evaluates a run's checkpoint the way the reproduction did
    (``checkpoint``: ``best.pt`` for a run selected on validation, whose test numbers are that model's)."""
    return "pns eval " + shlex.join([f"{run_dir}/{checkpoint}", "--split", split, "--k", *[str(k) for k in ks],
                                     "--rule", rule])
