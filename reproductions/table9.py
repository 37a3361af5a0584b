"""Table 9 (appendix): parameters and inference time of LAformer+PnS vs LAformer+HD at batch 12 and 32.

Timing data: the 74 real samples (with lanes) that ``multi_target_samples`` cuts from the Argoverse 2
scenario under ``<data_root>/av2_motion_forecasting_sample/<id>/`` (10 Hz, 20 + 30 points), collated
with ``collate_vehicle``. Every model is timed in the same process, interleaved repeat by repeat (so
background load hits all of them alike), after warm-up, under ``torch.inference_mode`` (CUDA
synchronised when the device is a GPU); the reported time is the median. Parameter counts are given
at the paper's nuScenes setting (D = 64, 5 modes, 5 + 12 points) and at the timed setting.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from pns_reproductions.common import (
    Effect,
    Measurement,
    Report,
    Row,
    base_setup,
    data_root_or_none,
    finish,
    form_available,
    make_parser,
    parse_args,
    pns_config,
)
from pns_reproductions.paper_numbers import paper

NUMBER = 9
METRICS = ["params", "time_ms"]
#: (row label, paper row, use_map, refinement)
MODELS = (
    ("LAformer+PnS", "LAformer+PnS", False, False),
    ("LAformer+HD", "LAformer+HD", True, False),
    ("LAformer+PnS (+refinement)", "LAformer+PnS", False, True),
    ("LAformer+HD (+refinement)", "LAformer+HD", True, True),
)


def build_parser():
    p = make_parser(NUMBER, __doc__.splitlines()[0], trains=False)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                   help="samples per batch (default: the paper's 12 32; 12 with --smoke)")
    p.add_argument("--repeats", type=int, default=None, help="timed forwards per model and batch (default 20)")
    p.add_argument("--warmup", type=int, default=None, help="untimed forwards first (default 3)")
    p.add_argument("--no-refinement-rows", dest="refinement_rows", action="store_false",
                   help="skip the rows with LAformer's stage-two refinement")
    return p


def scenario_dir(root: Path | None) -> Path | None:
    if root is None:
        return None
    base = root / "av2_motion_forecasting_sample"
    found = sorted(p.parent for p in base.glob("*/scenario_*.parquet")) if base.is_dir() else []
    return found[0] if found else None


def timed_form() -> str:
    """The PnS form timed: the paper's where this checkout has ``PnSConfig.paper()``, else the extended one."""
    return "paper" if form_available("paper") else "extended"


def spec(use_map: bool, refinement: bool, obs_len: int, pred_len: int):
    from pns_plugin.engine.models import ModelSpec

    kwargs = dict(hidden_dim=64, num_modes=5, obs_len=obs_len, pred_len=pred_len, use_map=use_map,
                  refinement=refinement)
    if use_map:
        kwargs["lane_top_k"] = 2
    return ModelSpec("laformer", kwargs, None if use_map else pns_config(timed_form()).to_dict())


def count(model_spec) -> int:
    from pns_plugin.engine.models import build_model

    return sum(p.numel() for p in build_model(model_spec).parameters())


def time_models(models: dict, batches: dict, device, warmup: int, repeats: int) -> dict:
    """``{(name, batch size): [ms, ...]}``: interleaved forwards, ``torch.inference_mode``, synchronised."""
    import torch

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    times: dict = {(n, b): [] for n in models for b in batches}
    with torch.inference_mode():
        for _ in range(warmup):
            for model in models.values():
                for batch in batches.values():
                    model(batch)
        sync()
        for _ in range(repeats):
            for name, model in models.items():
                for bs, batch in batches.items():
                    sync()
                    t0 = time.perf_counter()
                    model(batch)
                    sync()
                    times[(name, bs)].append(1000.0 * (time.perf_counter() - t0))
    return times


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    import torch

    from pns_plugin.engine.models import build_model
    from pns_plugin.engine.runtime import resolve_device

    args = parse_args(build_parser(), argv, allow_unknown)
    t0 = time.perf_counter()
    repeats = args.repeats or (2 if args.smoke else 20)
    warmup = args.warmup if args.warmup is not None else (1 if args.smoke else 3)
    if args.batch_sizes is None:
        args.batch_sizes = [12] if args.smoke else [12, 32]
    device = resolve_device(args.device)
    models_used = [m for m in MODELS if args.refinement_rows or not m[3]]
    root = data_root_or_none(args.data_root)
    scen = scenario_dir(root)
    print(f"Table 9: parameters and inference time on {device}, batches {args.batch_sizes}, "
          f"{warmup} warm-up + {repeats} timed forwards (median)", flush=True)

    # parameter counts: the paper's nuScenes setting (comparable to the paper's counts) and the timed setting
    params_nusc = {name: count(spec(use_map, refine, 5, 12)) for name, _, use_map, refine in models_used}
    params_timed = {name: count(spec(use_map, refine, 20, 30)) for name, _, use_map, refine in models_used}

    missing = None
    samples = []
    if scen is None:
        missing = "not run: Argoverse 2 sample (av2_motion_forecasting_sample/<id>/) not available under the data root"
    else:
        from pns_plugin.data.vehicle.argoverse2 import multi_target_samples

        samples = multi_target_samples(scen)
        if len(samples) < max(args.batch_sizes):
            missing = (f"not run: only {len(samples)} samples in {scen.name}, batch {max(args.batch_sizes)} "
                       "needs more")
    per_seed_times: dict = {}
    batch_info = {}
    if missing is None:
        from pns_plugin.data.vehicle.dataset import collate_vehicle

        batches = {bs: collate_vehicle(samples[:bs]).to(device) for bs in args.batch_sizes}
        batch_info = {bs: {"samples": bs, "agent_rows": int(b.agent_mask.any(-1).sum()),
                           "lane_segments": int(b.lane_mask.any(-1).sum()) if b.lane_mask is not None else 0}
                      for bs, b in batches.items()}
        for seed in args.seeds:
            torch.manual_seed(seed)
            models = {}
            for name, _, use_map, refine in models_used:
                model = build_model(spec(use_map, refine, 20, 30)).to(device)
                model.eval()
                models[name] = model
            times = time_models(models, batches, device, warmup, repeats)
            for key, values in times.items():
                per_seed_times.setdefault(key, []).append(values)
            print("  seed", seed, "  ".join(f"{n} b{b}: {statistics.median(v):.1f} ms" for (n, b), v in times.items()),
                  flush=True)

    rows: list[Row] = []
    effects: list[Effect] = []
    form = timed_form()
    for bs in args.batch_sizes:
        for name, paper_name, _, _refine in models_used:
            label = f"{name}, batch {bs}"
            paper_row = f"{paper_name}, batch {bs}" if bs in (12, 32) else None
            card = {"params_at_nuscenes_setting": params_nusc[name], "params_at_timed_setting": params_timed[name],
                    "timed_setting": "D = 64, 5 modes, 20 + 30 points (AV2 at 10 Hz)",
                    "params_setting": "D = 64, 5 modes, 5 + 12 points (nuScenes, the paper's)"}
            if missing:
                m = Measurement({"params": float(params_nusc[name])}, {"params": None},
                                {"params": [float(params_nusc[name])]}, list(args.seeds), [], 0.0, [], "-")
                rows.append(Row(label, NUMBER, paper_row, f"params measured; time {missing}", m,
                                extra_card=card, pns_form=form if "PnS" in name else None))
                continue
            runs = per_seed_times[(name, bs)]
            medians = [statistics.median(v) for v in runs]
            m = Measurement(
                {"params": float(params_nusc[name]), "time_ms": statistics.fmean(medians)},
                {"params": None, "time_ms": statistics.stdev(medians) if len(medians) > 1 else None},
                {"params": [float(params_nusc[name])] * len(medians), "time_ms": medians},
                list(args.seeds),
                [{"dataset": "argoverse2", "split": f"scenario {scen.name} (multi_target_samples)",
                  "num_samples": len(samples), "batch": batch_info[bs],
                  "time_ms_min": min(min(v) for v in runs), "time_ms_p90": _quantile(sum(runs, []), 0.9)}],
                0.0, [], "Argoverse 2 (one scenario, 10 Hz)")
            rows.append(Row(label, NUMBER, paper_row, "measured", m, standin=True, extra_card=card,
                            pns_form=form if "PnS" in name else None))
        if missing is None and bs in (12, 32):
            for suffix in ("", " (+refinement)"):
                if f"LAformer+HD{suffix}" in params_nusc:
                    effects.append(Effect(f"LAformer+HD{suffix} vs LAformer+PnS{suffix}, batch {bs}", "time_ms",
                                          f"LAformer+PnS{suffix}, batch {bs}", f"LAformer+HD{suffix}, batch {bs}"))
    effects.append(Effect("LAformer+HD vs LAformer+PnS (parameters)", "params",
                          f"LAformer+PnS, batch {args.batch_sizes[0]}", f"LAformer+HD, batch {args.batch_sizes[0]}"))
    setup = base_setup(
        args, None, number=NUMBER,
        ours="LAformer+PnS (map-free + PnS, K = 2) and LAformer+HD (lanes + lane-aware module), random weights "
             "(timing does not depend on them), stage one only and with the stage-two refinement",
        dataset=(f"Argoverse 2 scenario {scen.name}: {len(samples)} multi-target samples with lanes" if scen else
                 "Argoverse 2 sample: absent"),
        protocol=(f"batch = that many target-centric samples (each with its neighbours and lanes); {warmup} warm-up "
                  f"+ {repeats} timed forwards per model and batch, interleaved; median ms; torch.inference_mode; "
                  f"{'CUDA synchronised' if device.type == 'cuda' else 'CPU'}; "
                  f"torch threads {torch.get_num_threads()}"),
        timing_repeats=repeats, timing_warmup=warmup, batches=batch_info,
    )
    notes = [
        "The paper's 'batch size' counts agents (its text: 22 ms for 12 agents, 95 ms for 32 agents) on an "
        "unstated GPU; ours counts target-centric samples, each with its own neighbours and lane segments, on this "
        "machine's device. Absolute milliseconds are therefore not comparable; the +HD / +PnS ratio is.",
        "Parameters ('params') are counted at the paper's nuScenes setting (5 + 12 points, 5 modes). This "
        "re-implementation drops the official code's never-used weights and narrows its input rows (see "
        "backbones/laformer/model.py), so LAformer+HD is smaller than the paper's "
        f"{paper(NUMBER, 'LAformer+HD, batch 12', 'params').value / 1000:.0f}K; the paper's "
        f"{paper(NUMBER, 'LAformer+PnS, batch 12', 'params').value / 1000:.0f}K for LAformer+PnS matches no "
        "configuration of this code (the backbone's docstring gives the one reading of the official code that "
        "reproduces it).",
        "LAformer's forward always takes the ground-truth future (it checks its length and computes the loss), so "
        "each timed forward includes the loss heads (and, for +PnS, the predecessor labels); both models pay this.",
    ]
    report = Report(NUMBER, "Model size and inference speed", METRICS, rows, setup, notes, effects)
    report.extra_sections.append(("+HD / +PnS ratio, measured in one run", _ratios(rows, args.batch_sizes)))
    return finish(report, args, t0)


def _quantile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def _ratios(rows: list[Row], batch_sizes) -> str:
    by = {r.label: r for r in rows}
    lines = ["| batch | pair | paper time ratio (HD / PnS) | ours | paper params ratio | ours |",
             "|---|---|---|---|---|---|"]
    for bs in batch_sizes:
        for suffix in ("", " (+refinement)"):
            a, b = by.get(f"LAformer+PnS{suffix}, batch {bs}"), by.get(f"LAformer+HD{suffix}, batch {bs}")
            if a is None or b is None or a.measurement is None or b.measurement is None:
                continue
            pt = pp = "-"
            if bs in (12, 32):
                pa = paper(NUMBER, f"LAformer+PnS, batch {bs}", "time_ms")
                pb = paper(NUMBER, f"LAformer+HD, batch {bs}", "time_ms")
                pt = f"{pb.value / pa.value:.2f}"
                qa = paper(NUMBER, f"LAformer+PnS, batch {bs}", "params")
                qb = paper(NUMBER, f"LAformer+HD, batch {bs}", "params")
                pp = f"{qb.value / qa.value:.2f}"
            ta, tb = a.measurement.mean.get("time_ms"), b.measurement.mean.get("time_ms")
            ot = f"{tb / ta:.2f}" if ta and tb else "not run"
            op = f"{b.measurement.mean['params'] / a.measurement.mean['params']:.2f}"
            lines.append(f"| {bs} | LAformer+HD{suffix} / LAformer+PnS{suffix} | {pt} | {ot} | {pp} | {op} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
