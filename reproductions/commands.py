"""Every reproduction row is a ``pns train`` run: its specs are built from a ``pns train`` command line.

:func:`build_specs` turns ``pns train`` arguments into ``(DataSpec, ModelSpec, TrainConfig)`` through
the CLI's own parser and spec builder (``pns_plugin.apps.cli.build_parser`` and ``_specs``), then
applies the settings the CLI cannot express yet (each one recorded). :func:`train_command` goes the
other way — from specs to the full ``pns train ...`` command — and :func:`equivalence` checks that the
command rebuilds identical specs; its answer is stored on every run's card.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import replace
from typing import Any

__all__ = ["train_options", "specs_from_command", "build_specs", "train_command", "equivalence", "eval_command"]

#: ``ModelSpec.kwargs`` → ``pns train`` flag (booleans are ``store_true`` flags).
_MODEL_FLAGS = {"hidden_dim": "--hidden-dim", "num_modes": "--num-modes",
                "published_attention": "--published-attention", "use_map": "--use-map",
                "refinement": "--refinement", "loss_reduction": "--loss-reduction", "lane_top_k": "--lane-top-k"}
#: Kwargs derived from the data by ``_specs`` (never flags).
_DERIVED = ("obs_len", "pred_len")


def _train_parser():
    from pns_plugin.apps.cli import build_parser

    parser = build_parser()
    for action in parser._subparsers._group_actions:  # the sub-command table
        if "train" in action.choices:
            return parser, action.choices["train"]
    raise RuntimeError("pns has no train command")


def train_options() -> set[str]:
    """Every option string ``pns train`` accepts in this checkout."""
    _, train = _train_parser()
    return {s for a in train._actions for s in a.option_strings}


def specs_from_command(argv: list[str]):
    """``(DataSpec, ModelSpec, TrainConfig)`` exactly as ``pns train <argv>`` builds them."""
    from pns_plugin.apps.cli import _specs

    parser, _ = _train_parser()
    args = parser.parse_args(["train", *[str(a) for a in argv]])
    return _specs(args)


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
    from pns_plugin.engine.models import ModelSpec

    options = train_options()
    argv = [str(a) for a in argv]
    extra = dict(model_kwargs or {})
    for name in list(extra):
        flag = _MODEL_FLAGS.get(name)
        if flag and flag in options:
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


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def train_command(data, spec, cfg, out: str | None = None) -> list[str]:
    """The ``pns train`` arguments that ask for ``(data, spec, cfg)`` (check with :func:`equivalence`)."""
    from pns_plugin.data.spec import DataSpec

    default = DataSpec()
    # A field only one kind of data reads goes on the other kinds' commands only when it is set
    # (the same DataSpec is rebuilt either way): ETH/UCY's subset / protocol / min-agents, the vehicle
    # sets' rate / targets / map; the generated world reads neither.
    reads = {"eth_ucy": {"subset", "protocol", "min_agents"}, "world": set()}.get(
        data.dataset, {"rate_hz", "targets", "map"})

    def wanted(name: str) -> bool:
        return name in reads or getattr(data, name) != getattr(default, name)

    argv = ["--backbone", spec.backbone, "--dataset", data.dataset]
    if data.subset is not None and wanted("subset"):
        argv += ["--subset", data.subset]
    if wanted("protocol"):
        argv += ["--protocol", data.protocol]
    if data.data_root:
        argv += ["--data-root", data.data_root]
    argv += ["--batch-size", str(data.batch_size)]
    if wanted("min_agents"):
        argv += ["--min-agents", str(data.min_agents)]
    if wanted("rate_hz"):
        argv += ["--rate-hz", str(data.rate_hz)]
    if data.limit is not None:
        argv += ["--limit", str(data.limit)]
    if data.world.get("num_scenes") is not None:
        argv += ["--world-scenes", str(data.world["num_scenes"])]
    options = train_options()
    if "--targets" in options and getattr(data, "targets", None) is not None and wanted("targets"):
        argv += ["--targets", str(data.targets)]
    if "--map" in options and hasattr(data, "map") and wanted("map"):
        argv += ["--map", "none" if data.map is None else str(data.map)]  # explicit: None is not the default
    if "--nuscenes-version" in options and getattr(data, "nuscenes_version", "v1.0-trainval") != "v1.0-trainval":
        argv += ["--nuscenes-version", data.nuscenes_version]
    if getattr(data, "min_target_displacement", None) is not None:
        argv += ["--min-target-displacement", _fmt(float(data.min_target_displacement))]
    if getattr(data, "target_displacement_span", "future") != "future":
        argv += ["--target-displacement-span", data.target_displacement_span]
    if getattr(data, "val_fraction", None) is not None:
        argv += ["--val-fraction", _fmt(float(data.val_fraction))]
    if data.num_workers:
        argv += ["--num-workers", str(data.num_workers)]
    for name, value in spec.kwargs.items():
        if name in _DERIVED:
            continue
        flag = _MODEL_FLAGS.get(name, "--" + name.replace("_", "-"))
        if isinstance(value, bool):
            argv += [flag] if value else []
        else:
            argv += [flag, _fmt(value)]
    if spec.pns is None:
        argv.append("--no-pns")
    else:
        p = spec.pns
        form = p.get("form")
        if form is None:
            from pns_reproductions.forms import form_of

            form = form_of(p)
        if "--pns-form" in options:
            argv += ["--pns-form", form]
        argv += ["--top-k", str(p["top_k"]), "--lam", _fmt(float(p["loss_weight"])), "--distance", p["distance"]]
        if p.get("max_distance") is not None:
            argv += ["--max-distance", _fmt(float(p["max_distance"]))]
        if p.get("field_of_view") is not None:
            argv += ["--fov-deg", _fmt(round(math.degrees(p["field_of_view"]), 9))]
        if p.get("label_trace", "vertices") != "vertices":  # the polyline extension (absent from older specs)
            argv += ["--label-trace", p["label_trace"]]
    argv += ["--epochs", str(cfg.epochs), "--lr", _fmt(cfg.lr), "--eta-min", _fmt(cfg.eta_min),
             "--scheduler", cfg.scheduler, "--weight-decay", _fmt(cfg.weight_decay), "--seed", str(cfg.seed),
             "--device", cfg.device]
    from pns_plugin.engine.config import TrainConfig

    preset = TrainConfig.preset(spec.backbone) if spec.backbone in ("gatraj", "laformer") else TrainConfig()
    if cfg.clip is not None:
        argv += ["--clip", _fmt(cfg.clip)]
    elif preset.clip is not None:
        argv += ["--clip", "0"]  # off
    if cfg.milestones_frac:
        argv += ["--milestones-frac", *[_fmt(float(f)) for f in cfg.milestones_frac]]
    elif cfg.milestones and tuple(cfg.milestones) != tuple(preset.milestones):
        argv += ["--milestones", *[str(m) for m in cfg.milestones]]
    if cfg.gamma != preset.gamma:
        argv += ["--gamma", _fmt(cfg.gamma)]
    if cfg.warmup_frac:
        argv += ["--warmup-frac", _fmt(cfg.warmup_frac)]
    if cfg.schedule_unit != "epoch":
        argv += ["--schedule-unit", cfg.schedule_unit]
    if cfg.val_every:
        argv += ["--val-every", str(cfg.val_every)]
    if cfg.select_metric is not None:
        argv += ["--select-metric", cfg.select_metric]
    if cfg.patience:
        argv += ["--patience", str(cfg.patience)]
    if cfg.min_delta:
        argv += ["--min-delta", _fmt(cfg.min_delta)]
    if cfg.max_steps_per_epoch is not None:
        argv += ["--max-steps-per-epoch", str(cfg.max_steps_per_epoch)]
    if cfg.eval_every:
        argv += ["--eval-every", str(cfg.eval_every)]
    if cfg.checkpoint_every_steps:
        argv += ["--checkpoint-every-steps", str(cfg.checkpoint_every_steps)]
    if cfg.threads is not None:
        argv += ["--threads", str(cfg.threads)]
    if cfg.compile:
        argv.append("--compile")
    if not cfg.progress:
        argv.append("--no-progress")
    if out is not None:
        argv += ["--out", str(out)]
    return argv


def _differences(a: dict, b: dict, prefix: str) -> list[str]:
    return [f"{prefix}.{k}: run {a.get(k)!r}, pns train gives {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def equivalence(data, spec, cfg, out: str | None = None) -> dict[str, Any]:
    """``{"pns_train_command", "pns_train_equivalent", "differences"}``: the command and whether it rebuilds
    identical ``DataSpec`` / ``ModelSpec`` / ``TrainConfig`` (``differences`` lists the fields that differ)."""
    argv = train_command(data, spec, cfg, out)
    command = "pns train " + shlex.join(argv)
    try:
        d2, s2, c2 = specs_from_command(argv)
    except SystemExit as exc:  # a flag this checkout's CLI does not have
        return {"pns_train_command": command, "pns_train_equivalent": False,
                "differences": [f"pns train rejects the command (exit {exc.code}): a flag it lacks"]}
    diffs = (_differences(data.to_dict(), d2.to_dict(), "DataSpec") + _differences(spec.to_dict()["kwargs"],
             s2.kwargs, "ModelSpec.kwargs") + _differences(spec.pns or {}, s2.pns or {}, "ModelSpec.pns")
             + _differences(cfg.to_dict(), c2.to_dict(), "TrainConfig"))
    if spec.backbone != s2.backbone or (spec.pns is None) != (s2.pns is None):
        diffs.append(f"ModelSpec: run {spec.label}, pns train gives {s2.label}")
    return {"pns_train_command": command, "pns_train_equivalent": not diffs, "differences": diffs}


def eval_command(run_dir: str, split: str, ks: tuple[int, ...], rule: str, checkpoint: str = "last.pt") -> str:
    """The ``pns eval`` command that re-evaluates a run's checkpoint the way the reproduction did
    (``checkpoint``: ``best.pt`` for a run selected on validation, whose test numbers are that model's)."""
    return "pns eval " + shlex.join([f"{run_dir}/{checkpoint}", "--split", split, "--k", *[str(k) for k in ks],
                                     "--rule", rule])
