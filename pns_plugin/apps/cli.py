"""The ``pns`` command line: train, eval, baselines, probe, experiment, params, adapters, demo, plot-sample, reproduce.

Every flag maps to one field of ``TrainConfig``, ``DataSpec``, ``PnSConfig`` or the backbone's
constructor; ``pns train --help`` lists them with the published defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["main", "build_parser", "train_specs"]



def _add_data_args(p: argparse.ArgumentParser) -> None:
    from pns_plugin.apps.train_flags import FLAGS

    FLAGS.add_data_arguments(p)


def _add_train_args(p: argparse.ArgumentParser) -> None:
    """``pns train``'s settings (generated from the config fields, :mod:`pns_plugin.apps.train_flags`) and its
    run-folder flags."""
    from pns_plugin.apps.train_flags import FLAGS

    FLAGS.add_arguments(p)
    g = p.add_argument_group("run folder")
    g.add_argument("--out", default="runs/latest", help="run folder: metrics.csv/json, last.pt, eval.json")
    g.add_argument("--resume", action="store_true",
                   help="continue from <out>/last.pt, which must exist and come from the same settings")
    g.add_argument("--resume-if-present", action="store_true",
                   help="continue from <out>/last.pt when it exists, else train from scratch")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pns", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train", help="train a backbone ± PnS")
    _add_train_args(p)

    p = sub.add_parser("eval", help="evaluate a checkpoint, print and save metrics and the protocol card")
    p.add_argument("checkpoint")
    p.add_argument("--split", default="test")
    p.add_argument("--data-root", default=None)
    p.add_argument("--k", type=int, nargs="+", default=None, help="K values (default: 20 1 or 5 10 1)")
    p.add_argument("--rule", default="per_agent", choices=["per_agent", "per_agent_fde", "per_scene"])
    p.add_argument("--device", default="auto")
    p.add_argument("--nonfinite-as-miss", action="store_true",
                   help="score targets with NaN/inf predictions as misses (left out of minADE/minFDE, counted in "
                        "MR and in num_nonfinite) instead of refusing to score the checkpoint")
    p.add_argument("--out", default=None,
                   help="JSON file (default: eval_<split>_<checkpoint name>.json beside the checkpoint; never a "
                        "training run's own eval_<split>.json)")
    p.add_argument("--per-target", default=None, metavar="FILE",
                   help="write one row per target (sample id, agent id, minADE/minFDE/MR per K, has-predecessor "
                        "fraction) to FILE (.jsonl or .csv)")
    p.add_argument("--strata", default=None, choices=["predecessor"],
                   help="predecessor: the metrics again for the targets with / without a predecessor (d* <= 1 m, "
                        "pns probe's threshold, for at least half the future)")

    p = sub.add_parser("interventions", help="does a trained model's decoder read X^K? (shuffle / mean / oracle)")
    from pns_plugin.apps.interventions import add_arguments as _intervention_args

    _intervention_args(p)

    p = sub.add_parser("convert-checkpoint",
                       help="re-save a checkpoint in the safe form (tensors, plain containers and numbers only)")
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--trust", action="store_true",
                   help="read SRC with torch's full unpickler, which can run code: only for your own old files")

    p = sub.add_parser("params", help="parameter counts of the bundled models (± PnS)")
    p.add_argument("--backbone", default="all", choices=["all", "gatraj", "laformer"])

    sub.add_parser("adapters", help="list the registered PnS adapters")

    p = sub.add_parser("demo", help="the predecessor world: GATraj vs GATraj+PnS, with figures")
    p.add_argument("--out", default="demo_out")
    p.add_argument("--backbone", default="gatraj", choices=["gatraj", "laformer"],
                   help="gatraj (scene batches) or laformer (map-free, one target-centric sample per agent)")
    p.add_argument("--epochs", type=int, default=None, help="default 20 (GATraj) / 16 (LAformer)")
    p.add_argument("--scenes", type=int, default=None,
                   help="training scenes of the generated world (default 1200 (GATraj) / 600 (LAformer))")
    p.add_argument("--hidden-dim", type=int, default=None, help="backbone width D (default 32)")
    p.add_argument("--loss-weight", type=float, default=None, help="λ of the PnS loss (default 0.01, see DemoConfig)")
    p.add_argument("--no-predecessor-prob", type=float, default=None, metavar="P",
                   help="fraction of the world's scenes with nobody past any turn (default: the demo world's 0.1; "
                        "1.0: no predecessors at all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto")
    p.add_argument("--quick", action="store_true", help="a much shorter run (smoke test)")
    p.add_argument("--sequential", action="store_true", help="train the two models one after the other")
    p.add_argument("--threads", type=int, default=1, help="torch threads per training process (default 1)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument("--ablation", action="store_true",
                   help="GATraj; the fair control; PnS paper form; PnS extended; extended with λ = 0, over --seeds")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="--ablation: seeds (default 0 1 2)")
    p.add_argument("--smoke", action="store_true", help="--ablation: every path in seconds on a tiny world")

    p = sub.add_parser("plot-sample",
                       help="draw one sample: lanes, target, neighbours; a checkpoint's modes and predecessors")
    _add_data_args(p)
    p.set_defaults(dataset=None)  # with --checkpoint and no --dataset: the checkpoint's data spec
    g = p.add_argument_group("sample")
    g.add_argument("--split", default="test", help="train, val or test")
    g.add_argument("--index", type=int, default=0, help="sample (vehicle data) or scene (pedestrian data) in the split")
    g.add_argument("--agent", type=int, default=None, help="scene data: the agent drawn as the target")
    g.add_argument("--step", type=int, default=None, help="future step (1-based) of the top-K predecessors")
    g.add_argument("--checkpoint", default=None,
                   help="pns train checkpoint: draw its modes and PnS predecessors (its data spec unless --dataset)")
    g.add_argument("--out", default=None, help="PNG to write (default plot_<dataset>_<split>_<index>.png)")

    p = sub.add_parser("baselines", help="trivial baselines (stationary, constant velocity, multi-modal CV "
                                         "fitted on train) scored like a model on one split")
    _add_data_args(p)
    g = p.add_argument_group("baselines")
    g.add_argument("--split", default="test", help="split to evaluate (the multi-modal CV is fitted on train)")
    g.add_argument("--k", type=int, nargs="+", default=None,
                   help="K values (default: 20 1 for scene data, 10 5 1 for vehicle data)")
    g.add_argument("--rule", default="per_agent", choices=["per_agent", "per_agent_fde", "per_scene"])
    g.add_argument("--seed", type=int, default=0, help="DataSpec seed (the generated world follows it)")
    g.add_argument("--out", default=None, help="JSON file: every baseline's metrics and the protocol card")
    g.add_argument("--no-progress", dest="progress", action="store_false")

    p = sub.add_parser("probe", help="where predecessors exist in a dataset, before training: d* against a "
                                     "cross-scene null, trivial tracers, a verdict (probe.json, .md, .png)")
    _add_data_args(p)
    from pns_plugin.apps.probe import add_arguments as _probe_args

    _probe_args(p)

    p = sub.add_parser("experiment", help="a paired-seed comparison of your own from a TOML spec: effects with CIs, "
                                          "the competence gate, verdicts, a probe and a figure")
    from pns_plugin.experiments.cli import add_arguments as _experiment_args

    _experiment_args(p)

    for ep in _command_entry_points().values():
        p = sub.add_parser(ep.name, add_help=False, help=f"{ep.name} [args] (from {ep.value.partition(':')[0]})")
        p.add_argument("rest", nargs=argparse.REMAINDER, help=f"arguments passed to {ep.value}")
    return parser


#: Entry-point group of extra ``pns`` subcommands: ``name = "package.module:main"``, where
#: ``main(argv: list[str]) -> int``. ``pns reproduce`` comes from this group (declared by the
#: reproductions package), so the library never imports ``pns_reproductions`` itself.
COMMANDS_GROUP = "pns_plugin.commands"
_BUILTIN = ("train", "eval", "params", "adapters", "demo", "plot-sample", "baselines", "probe", "experiment")


def _command_entry_points() -> dict:
    import importlib.metadata

    found = {}
    for ep in importlib.metadata.entry_points(group=COMMANDS_GROUP):
        if ep.name not in _BUILTIN and ep.name not in found:
            found[ep.name] = ep
    return found


# ---------------------------------------------------------------------------- train
def train_specs(args: argparse.Namespace):
    """``(DataSpec, ModelSpec, TrainConfig)`` of parsed ``pns train`` flags (:mod:`pns_plugin.apps.train_flags`)."""
    from pns_plugin.apps.train_flags import FLAGS

    return FLAGS.specs(args)


def _check_data_flags(args: argparse.Namespace) -> None:
    """One-line errors for data flags that the data layer would pass on to torch or numpy unchecked."""
    from pns_plugin.apps.train_flags import FLAGS

    FLAGS.check(args)


def _data_label(data) -> str:
    """``eth_ucy/zara2`` for pedestrian scenes (the held-out subset), the dataset name otherwise."""
    return f"{data.dataset}/{data.subset}" if data.dataset == "eth_ucy" else data.dataset


def cmd_train(args: argparse.Namespace) -> int:
    data, model_spec, train_cfg = train_specs(args)
    from pns_plugin.engine.models import run_label
    from pns_plugin.engine.run import run_training

    if args.resume and args.resume_if_present:
        from pns_plugin.core.errors import ConfigError

        raise ConfigError("give --resume (last.pt must exist) or --resume-if-present (start from scratch without "
                          "it), not both")
    result = run_training(data, model_spec, train_cfg, args.out, resume=args.resume,
                          resume_if_present=args.resume_if_present)
    from pns_plugin.engine.evaluation import format_metrics

    if result.get("rank", 0) != 0:
        return 0  # under torchrun rank 0 alone reports

    from pns_plugin.engine.evaluation import split_strata

    card = result["card"]
    if result["history"]:
        last = result["history"][-1]
        print(f"{run_label(model_spec, data)} on {_data_label(data)}: "
              f"{last['epoch']} of {train_cfg.epochs} epochs, last epoch {last['epoch_time_s']:.1f} s, "
              f"{card['environment']['torch_threads']} thread(s)")
    if "training_targets" in card:
        t = card["training_targets"]
        print(f"training targets: {t['kept']} reach >= {t['min_target_displacement']:g} m over the {t['span']} "
              f"({t['dropped']} dropped)")
    selection = card.get("selection")
    if selection is not None:
        stop = ", stopped on the plateau rule" if selection["stopped_early"] else ""
        print(f"selected on val: epoch {selection['selected_epoch']} of {selection['epochs_trained']} "
              f"({selection['metric'].split()[0]} = {selection['value']:.4f}{stop}); test with that model:")
    every, moving = split_strata(result["eval"])
    print(format_metrics(every))
    _print_trivial_tracers(data, model_spec, every)
    if moving:
        print(f"moving targets ({card.get('moving_targets')}; n = {moving.get('num_agents')}): "
              + format_metrics({k: v for k, v in moving.items() if k != "num_agents"}))
    print(f"checkpoint: {result['checkpoint']}  metrics: {Path(args.out) / 'metrics.csv'}")
    return 0


def eval_output_path(checkpoint: str | Path, split: str) -> Path:
    """Where ``pns eval`` writes by default: ``eval_<split>_<checkpoint stem>.json`` beside the checkpoint
    (``run/last.pt`` -> ``run/eval_test_last.json``), never the training's own ``eval_<split>.json``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"eval_{split}_{checkpoint.stem}.json")


def _refuse_overwriting_a_run_file(out: Path) -> None:
    """A one-line error when ``out`` is a file ``pns eval`` must not replace: a training run's card (its
    ``protocol_card`` has the run's schedule, epochs and world size and no ``checkpoint``) or a checkpoint."""
    from pns_plugin.core.errors import InputError

    if not out.is_file():
        return
    with open(out, "rb") as fh:
        head = fh.read(8)
    if head == b"PNSCKPT1":
        raise InputError(f"--out {out} is a checkpoint; pns eval writes a JSON file: choose another --out")
    try:
        card = json.loads(out.read_text()).get("protocol_card")
    except (ValueError, UnicodeDecodeError, AttributeError):
        return
    if isinstance(card, dict) and "checkpoint" not in card and ("schedule" in card or "world_size" in card):
        raise InputError(f"--out {out} is the card of a training run (written by pns train: its schedule, epochs, "
                         "world size and selection); pns eval never replaces it: choose another --out")


def _print_trivial_tracers(data, model_spec, metrics: dict) -> None:
    """``pns train``: the trivial tracers of the evaluated split beside the trained tracer's top-1 accuracy
    (from the data alone: the candidates and labels that model is scored on)."""
    if "pns_top1_acc" not in metrics or model_spec.pns is None:
        return
    from pns_plugin.engine.probe import format_tracing, neighbor_box, trivial_tracers

    split = "test"
    tracers = trivial_tracers(data, split, model_spec.pns, neighbor_box(model_spec))
    print(format_tracing({**metrics, **tracers}))


def cmd_eval(args: argparse.Namespace) -> int:
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.checkpoint import load_checkpoint_file
    from pns_plugin.engine.evaluation import check_ks, evaluate, format_metrics, protocol_card
    from pns_plugin.engine.models import build_model, model_num_modes, run_label
    from pns_plugin.engine.runtime import resolve_device
    from pns_plugin.engine.spec_checks import checked_checkpoint_specs
    from pns_plugin.utils.atomic import atomic_write_bytes

    out = Path(args.out) if args.out else eval_output_path(args.checkpoint, args.split)
    _refuse_overwriting_a_run_file(out)
    payload = load_checkpoint_file(args.checkpoint)
    spec, data = checked_checkpoint_specs(args.checkpoint, payload)  # before a model or a world is built
    if args.data_root:
        data = dataclasses.replace(data, data_root=args.data_root)
    from pns_plugin.engine.evaluation import default_ks

    ks = check_ks(tuple(args.k) if args.k else default_ks(spec), model_num_modes(spec), "--k")
    from pns_plugin.engine.checkpoint import CheckpointError

    try:
        model = build_model(spec)
        model.load_state_dict(payload["model"])
    except (ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{args.checkpoint}: cannot rebuild its model {spec.label}: {exc}") from exc
    device = resolve_device(args.device)
    model.to(device)
    loader = build_loader(data, args.split, train=False)
    from pns_plugin.data.vehicle.moving import MOVING_THRESHOLD, moving_rule
    from pns_plugin.engine.environment import run_environment
    from pns_plugin.engine.evaluation import split_strata

    moving_at = MOVING_THRESHOLD if data.kind == "vehicle" else None
    recorder = _per_target_recorder(args, spec)
    metrics = evaluate(model, loader, ks, args.rule, device, progress=True, moving_threshold=moving_at,
                       nonfinite_as_miss=args.nonfinite_as_miss, tracers=True, per_target=recorder)
    from pns_plugin.engine.probe import format_tracing, split_tracers

    metrics, tracing = split_tracers(metrics)  # the metrics keep training's keys; the tracers are saved beside them
    card = protocol_card(data, loader, args.split, args.rule, ks)
    card.update(model=run_label(spec, data), checkpoint=str(args.checkpoint), epoch=payload.get("epoch"),
                device=str(device), environment=run_environment(device),
                trained_with=payload.get("environment"))
    if args.nonfinite_as_miss:
        card["nonfinite_predictions"] = {
            "targets": metrics["num_nonfinite"],
            "rule": "--nonfinite-as-miss: a target with a NaN/inf in its predicted modes or mode logits is a miss at "
                    "every K (MR, MRmax) and is left out of minADE/minFDE (means over the finite targets)"}
    from pns_plugin.engine.run import pns_card

    card.update(pns_card(model))
    if moving_at is not None:
        card.update(moving_targets=moving_rule(moving_at), num_moving=metrics.get("num_moving"))
    extra = _write_per_target(args, recorder, ks)
    if tracing:
        extra["trivial_tracers"] = tracing
    atomic_write_bytes(out, json.dumps({"metrics": metrics, "protocol_card": card, **extra}, indent=2,
                                       default=str).encode())
    print(f"{run_label(spec, data)}  {_data_label(data)} {args.split}  ({card.get('best_of_k_rule')})")
    every, moving = split_strata(metrics)
    print(format_metrics(every))  # all targets: the line INDEX.json records
    if format_tracing({**every, **tracing}):
        print(format_tracing({**every, **tracing}))  # the trained tracer beside the trivial ones (same steps)
    _print_strata(extra, ks)
    if moving:
        print(f"moving targets ({card['moving_targets']}; n = {moving.get('num_agents')}): "
              + format_metrics({k: v for k, v in moving.items() if k != "num_agents"}))
    if args.nonfinite_as_miss:
        print(f"non-finite predictions: {metrics['num_nonfinite']} of {int(metrics['num_agents'])} targets, counted "
              "as misses and left out of minADE/minFDE (--nonfinite-as-miss)")
    print(f"saved: {out}")
    return 0


def _per_target_recorder(args: argparse.Namespace, spec):
    """``pns eval --per-target / --strata``: a recorder of per-target rows, or ``None``."""
    if args.per_target is None and args.strata is None:
        return None
    from pns_plugin.engine.strata import PerTargetRecorder

    if args.per_target is not None and Path(args.per_target).suffix not in (".jsonl", ".csv"):
        from pns_plugin.core.errors import InputError

        raise InputError(f"--per-target {args.per_target}: the file must end in .jsonl or .csv")

    return PerTargetRecorder.for_spec(spec)


def _write_per_target(args: argparse.Namespace, recorder, ks) -> dict:
    """Write ``--per-target``; the ``strata`` entry of the eval JSON with ``--strata``."""
    if recorder is None:
        return {}
    from pns_plugin.engine.strata import strata_metrics, write_per_target

    extra: dict[str, Any] = {}
    if args.per_target is not None:
        extra["per_target"] = str(write_per_target(recorder.rows, args.per_target))
    if args.strata == "predecessor":
        extra["strata"] = {"predecessor": strata_metrics(recorder.rows, ks)}
    return extra


def _print_strata(extra: dict, ks) -> None:
    if "strata" in extra:
        from pns_plugin.engine.strata import format_strata

        strata = extra["strata"]["predecessor"]
        print(f"strata ({strata['rule']}):")
        print(format_strata(strata, ks))
    if "per_target" in extra:
        print(f"per-target rows: {extra['per_target']}")


def cmd_convert_checkpoint(args: argparse.Namespace) -> int:
    """``pns convert-checkpoint SRC DST [--trust]``: SRC re-saved through the safe writer as DST."""
    from pns_plugin.engine.checkpoint import convert_checkpoint

    out = convert_checkpoint(args.src, args.dst, trust=args.trust)
    print(f"wrote {out} (loads with torch.load(weights_only=True))")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    from pns_plugin.engine.models import ModelSpec, build_model
    from pns_plugin.utils.params import count_parameters

    rows = []
    if args.backbone in ("all", "gatraj"):
        for published in (True, False):
            for pns in (None, {}):
                spec = ModelSpec("gatraj", {"published_attention": published}, pns)
                n = count_parameters(build_model(spec))
                rows.append((spec.label + (" (published attention)" if published else ""), n))
    if args.backbone in ("all", "laformer"):
        for use_map in (False, True):
            for pns in (None, {}):
                # the paper's nuScenes setting: 5 observed + 12 predicted points, 5 modes
                spec = ModelSpec("laformer", {"use_map": use_map, "obs_len": 5, "pred_len": 12}, pns)
                rows.append((spec.label, count_parameters(build_model(spec))))
    width = max(len(r[0]) for r in rows)
    for name, n in rows:
        print(f"{name:<{width}}  {n:>9,d}")
    print("reference: official GATraj 293,131; paper LAformer+HD 482K (checkpoint 482,003), LAformer+PnS 377K")
    return 0


def cmd_adapters(_: argparse.Namespace) -> int:
    from pns_plugin.registry import list_adapters

    infos = list_adapters()
    if not infos:
        print("no adapters registered")
    for info in infos:
        print(f"{info.name:<12} {info.description}")
    return 0


def cmd_plot_sample(args: argparse.Namespace) -> int:
    """``pns plot-sample``: one sample drawn to a PNG (:func:`pns_plugin.apps.viz.plot_sample`); prints its path."""
    from pns_plugin.apps.viz import plot_sample
    from pns_plugin.core.errors import InputError

    if args.dataset is None and args.checkpoint is None:
        raise InputError("plot-sample needs --dataset or --checkpoint")
    _check_data_flags(args)
    fields: dict[str, Any] = {}
    if args.dataset is not None:  # else the checkpoint's DataSpec, whole
        if args.map is not None:
            fields["map"] = None if args.map == "none" else args.map
        fields.update(subset=args.subset, protocol=args.protocol, min_agents=args.min_agents, rate_hz=args.rate_hz,
                      limit=args.limit, targets=args.targets, nuscenes_version=args.nuscenes_version,
                      world={"num_scenes": args.world_scenes} if args.world_scenes is not None else {})
    out = args.out or f"plot_{args.dataset or 'checkpoint'}_{args.split}_{args.index}.png"
    fig = plot_sample(args.dataset, out, split=args.split, index=args.index, checkpoint=args.checkpoint,
                      agent=args.agent, step=None if args.step is None else args.step - 1, data_root=args.data_root,
                      **fields)
    print(fig.path)
    return 0


def cmd_baselines(args: argparse.Namespace) -> int:
    """``pns baselines``: every trivial baseline's metrics on ``--split`` (:func:`~pns_plugin.engine.baselines.
    evaluate_baselines`), printed; with ``--out``, written as JSON with the protocol card."""
    from pns_plugin.core.errors import ConfigError
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.baselines import evaluate_baselines
    from pns_plugin.engine.evaluation import format_metrics
    from pns_plugin.utils.atomic import atomic_write_bytes

    _check_data_flags(args)
    if args.k is not None and min(args.k) < 1:
        raise ConfigError(f"--k: every K must be >= 1, got {args.k}")
    if args.batch_size is not None and args.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {args.batch_size}")
    chosen_map = {} if args.map is None else {"map": None if args.map == "none" else args.map}
    world = {"num_scenes": args.world_scenes} if args.world_scenes is not None else {}
    data = DataSpec(args.dataset, args.subset, args.protocol, args.data_root, args.batch_size or 32,
                    args.min_agents, args.rate_hz, args.limit, world, targets=args.targets,
                    nuscenes_version=args.nuscenes_version, num_workers=args.num_workers, seed=args.seed,
                    **chosen_map)
    ks = tuple(args.k) if args.k else ((20, 1) if data.kind == "scene" else (10, 5, 1))
    result = evaluate_baselines(data, args.split, ks, args.rule, progress=args.progress)
    card = result["protocol_card"]
    print(f"trivial baselines  {_data_label(data)} {args.split}  ({card.get('best_of_k_rule')}; "
          f"multi-modal CV fitted on {card['fitted_on']}, {card['num_fit_targets']} targets)")
    keys = [f"{m}_{k}" for k in ks for m in ("minADE", "minFDE")]
    width = max(len(n) for n in result["metrics"])
    for name, metrics in result["metrics"].items():
        print(f"{name:<{width}}  {format_metrics(metrics, keys)}  num_agents={metrics['num_agents']:.0f}")
    if args.out:
        atomic_write_bytes(Path(args.out), json.dumps(result, indent=2, default=str).encode())
        print(f"saved: {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The ``pns`` entry point. Every error of the package (a :class:`~pns_plugin.core.errors.PnSError`:
    bad data, settings, checkpoints, unknown models) ends in one line, ``pns: error: <message>`` on
    stderr, and exit status 2 (no traceback)."""
    from pns_plugin.core.errors import PnSError

    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except PnSError as exc:
        message = " ".join(str(exc).split())  # one line, whatever the message holds
        print(f"pns: error: {message}", file=sys.stderr)
        return 2


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "train":
        return cmd_train(args)
    if args.command == "eval":
        return cmd_eval(args)
    if args.command == "params":
        return cmd_params(args)
    if args.command == "interventions":
        from pns_plugin.apps.interventions import run_cli

        return run_cli(args)
    if args.command == "convert-checkpoint":
        return cmd_convert_checkpoint(args)
    if args.command == "adapters":
        return cmd_adapters(args)
    if args.command == "demo":
        from pns_plugin.apps.demo import run_demo_cli

        return run_demo_cli(args)
    if args.command == "plot-sample":
        return cmd_plot_sample(args)
    if args.command == "baselines":
        return cmd_baselines(args)
    if args.command == "probe":
        from pns_plugin.apps.probe import run_cli as run_probe

        return run_probe(args)
    if args.command == "experiment":
        from pns_plugin.experiments.cli import run_cli as run_experiment

        return run_experiment(args)
    command = _command_entry_points().get(args.command)
    if command is None:
        raise AssertionError(args.command)
    return int(command.load()(list(args.rest)) or 0)


if __name__ == "__main__":
    sys.exit(main())
