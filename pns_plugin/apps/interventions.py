"""``pns interventions``: does a trained model's decoder read ``X^K``? Four evaluations of one checkpoint.

The rows (same model, same split, same metrics; only what reaches the decoder changes):

- ``as trained``: the model as it is;
- ``X^K shuffled across successors``: every successor gets another successor's ``X^K`` (a fixed permutation);
- ``X^K replaced by its batch mean``: the predecessors carry no information about this successor;
- ``true predecessor forced into slot 1``: the label (the candidate nearest to the ground truth, Eq. 8) is
  put first at every labelled step, as if tracing were perfect.

If the first three rows agree, the decoder ignores ``X^K`` and no tracing accuracy can change the
trajectories; if the last row is much better than the first, better tracing would pay.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import InputError

__all__ = ["INTERVENTION_ROWS", "run_interventions", "format_interventions", "main"]

#: ``(row label, PnSModule.intervention)`` in print order.
INTERVENTION_ROWS = (
    ("as trained", None),
    ("X^K shuffled across successors", "shuffle"),
    ("X^K replaced by its batch mean", "mean"),
    ("true predecessor forced into slot 1", "oracle"),
)


def run_interventions(model, loader, ks: tuple[int, ...] = (20, 1), device: str = "cpu",
                      rule: str = "per_agent", progress: bool = False) -> list[dict[str, Any]]:
    """Evaluate an attached ``model`` under each of :data:`INTERVENTION_ROWS`.

    Args:
        model: a model with PnS attached (``pns_plugin.attach``).
        loader: the evaluation loader (its batches must carry the future: the oracle row needs labels).
        ks: best-of-K values.
        device, rule, progress: as :func:`pns_plugin.engine.evaluation.evaluate`.

    Returns:
        One dict per row: ``{"row", "intervention", "metrics"}`` (``metrics`` as ``evaluate`` returns them).
    """
    from pns_plugin.attach import is_attached
    from pns_plugin.engine.evaluation import evaluate

    if not is_attached(model):
        raise InputError("pns interventions needs a model with PnS attached (a checkpoint trained with --pns)")
    pns = model.get_submodule("pns")
    rows = []
    try:
        for label, intervention in INTERVENTION_ROWS:
            pns.intervention = intervention
            rows.append({"row": label, "intervention": intervention,
                         "metrics": evaluate(model, loader, ks, rule, device, progress=progress,
                                             tracers=intervention is None)})
    finally:
        pns.intervention = None
    return rows


def format_interventions(rows: list[dict[str, Any]], ks: tuple[int, ...]) -> str:
    """A plain-text table: one line per row, minADE/minFDE per K and the tracing accuracy."""
    keys = [f"{m}_{k}" for k in ks for m in ("minADE", "minFDE")]
    head = f"{'intervention':<38}" + "".join(f"{k:>11}" for k in keys) + f"{'PnS top-1':>11}"
    lines = [head]
    for r in rows:
        m = r["metrics"]
        acc = m.get("pns_top1_acc", float("nan"))
        lines.append(f"{r['row']:<38}" + "".join(f"{m[k]:>11.4f}" for k in keys) + f"{acc:>11.3f}")
    from pns_plugin.engine.probe import format_tracing

    trained = next((r["metrics"] for r in rows if r["intervention"] is None), None)
    if trained is not None and format_tracing(trained):
        lines.append(f"as trained, beside the trivial tracers (same labelled steps): {format_tracing(trained)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``pns interventions CHECKPOINT [--split test] [--k 20 1] [--out FILE]``."""
    p = argparse.ArgumentParser(prog="pns interventions", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    return run_cli(args)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a `pns train` checkpoint of a model with PnS")
    p.add_argument("--split", default="test", help="train, val or test (default test)")
    p.add_argument("--data-root", default=None)
    p.add_argument("--k", type=int, nargs="+", default=None, help="K values (default: the model's, e.g. 20 1)")
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument("--out", default=None, help="JSON file (default: interventions_<split>.json beside the checkpoint)")


def run_cli(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from pns_plugin.apps.plot_sample import load_model
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.evaluation import check_ks, default_ks
    from pns_plugin.engine.models import model_num_modes
    from pns_plugin.engine.runtime import resolve_device
    from pns_plugin.utils.atomic import atomic_write_text

    if args.threads:
        torch.set_num_threads(args.threads)
    model, spec, data = load_model(args.checkpoint)
    if spec.pns is None:
        raise InputError(f"{args.checkpoint} is a model without PnS ({spec.label}); interventions need PnS")
    if args.data_root:
        data = dataclasses.replace(data, data_root=args.data_root)
    device = resolve_device(args.device)
    model.to(device)
    ks = check_ks(tuple(args.k) if args.k else default_ks(spec), model_num_modes(spec), "--k")
    loader = build_loader(data, args.split, train=False)
    rows = run_interventions(model, loader, ks, device, progress=True)
    text = format_interventions(rows, ks)
    print(f"{spec.label} ({model.get_submodule('pns').config.form} form), {data.dataset} {args.split}")
    print(text)
    out = Path(args.out) if args.out else Path(args.checkpoint).with_name(f"interventions_{args.split}.json")
    atomic_write_text(out, json.dumps({"checkpoint": str(args.checkpoint), "split": args.split, "ks": list(ks),
                                       "pns_form": model.get_submodule("pns").config.form, "rows": rows},
                                      indent=2, default=str) + "\n")
    print(f"saved: {out}")
    return 0
