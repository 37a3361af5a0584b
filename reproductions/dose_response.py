"""``pns reproduce dose``: does the probe predict the gain? PnS effects on the world against its no_predecessor_prob.

For each p (the fraction of scenes with nobody past any turn; 1.0: no predecessors) and seed, the demo's ablation
arms (:func:`pns_plugin.apps.demo.ablation_specs`: the demo's world and budget, only p changed) are trained and
:func:`pns_plugin.engine.probe.probe` measures the same world's test split (vertex form); the effects, paired over
seeds (:func:`pns_plugin.experiments.stats.effect_entry`: 95 % t CI, verdict against "decrease"), go beside the
probe's P(real < null) in ``dose_response.json`` / ``.md`` / ``.png``. A run whose ``dose_run.json`` holds the same
configuration (specs, K, training-code version, the fair control's source) is never trained again; ``--resume``
also continues an interrupted run from its ``last.pt`` (the trainer resumes bit for bit). Probes are cached alike.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from pns_reproductions.tables import DEFAULT_WORK, check_tree, portable_argv

from pns_plugin.experiments.stats import MIN_SEEDS, effect_entry, relative_changes

__all__ = ["ROWS", "DEFAULT_ROWS", "DEFAULT_PROBS", "METRICS", "OUT", "plan", "train_job", "probe_world",
           "comparisons", "effects", "sweep", "markdown", "figure", "main"]

#: ``--rows`` name → the demo ablation's row (:data:`pns_plugin.apps.demo.ABLATION_ROWS`), and its short name.
ROWS = {"gatraj": "GATraj", "fair_control": "GATraj + fair control", "paper": "GATraj+PnS (paper form)",
        "paper_demo_lambda": "GATraj+PnS (paper form, demo λ)", "extended": "GATraj+PnS (extended)"}
LABELS = {"gatraj": "GATraj", "fair_control": "fair control", "paper": "paper form",
          "paper_demo_lambda": "paper form (demo λ)", "extended": "extended"}
#: The paper form at the paper's λ = 0.5; its demo-λ row (``paper_demo_lambda``) gave the same effect in the
#: demo's 5-seed ablation (minFDE_20 −14.1 % vs −14.7 %) and is left out by default.
DEFAULT_ROWS = ("gatraj", "fair_control", "paper", "extended")
BASELINES, FORMS = ("gatraj", "fair_control"), {"paper": "paper", "paper_demo_lambda": "paper", "extended": "extended"}
#: From no predecessors (1.0) to the demo world's own value (``DEMO_WORLD["no_predecessor_prob"]``).
DEFAULT_PROBS = (1.0, 0.7, 0.4, 0.1)
METRICS, KS = ("minFDE_20", "minADE_20"), (20, 1)
OUT = Path(__file__).resolve().parent / "results" / "dose_response"
RESULT, STARTED, PROBE = "dose_run.json", "dose_started.json", "dose_probe.json"
PROBE_KEYS = ("p_real_below_null", "p_ci95", "verdict", "below_cv_error", "label_stability",
              "targets_with_predecessor", "labelled_steps", "tracers")


def _read(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None  # written atomically: whole or absent


def _write(path: Path, payload: dict[str, Any] | str) -> None:
    from pns_plugin.utils.atomic import atomic_write_text

    atomic_write_text(path, payload if isinstance(payload, str) else json.dumps(payload, indent=1, default=str) + "\n")


def _identity(data, spec=None, train=None) -> dict[str, Any]:
    """What a run (or a probe, without ``spec`` / ``train``) computes from, as JSON reads it back."""
    from pns_plugin.apps.demo import FairControl, fair_control_gatraj
    from pns_plugin.experiments.provenance import code_version

    control = inspect.getsource(FairControl) + inspect.getsource(fair_control_gatraj)
    key = {"data": {k: v for k, v in data.to_dict().items() if k not in ("num_workers", "data_root")},
           "code_version": code_version(), "fair_control": hashlib.sha256(control.encode()).hexdigest()[:16]}
    if spec is not None:
        key.update(model=spec.to_dict(), train={k: v for k, v in train.to_dict().items() if k != "progress"}, ks=KS)
    return json.loads(json.dumps(key, default=str))


def plan(cfg, probs, seeds, rows, work: Path) -> list[dict[str, Any]]:
    """One job per (p, seed, row): ``{"p", "seed", "row", "data", "spec", "train", "dir", "config"}``."""
    from pns_plugin.apps.demo import ablation_specs

    jobs = []
    for p in probs:
        for seed in seeds:
            data, train, specs, _ = ablation_specs(replace(cfg, seed=seed, no_predecessor_prob=p))
            train = replace(train, progress=False)
            for row in rows:
                spec = specs[ROWS[row]]
                jobs.append({"p": p, "seed": seed, "row": row, "data": data, "spec": spec, "train": train, "dir":
                             str(work / f"p{p:g}" / f"seed{seed}" / row), "config": _identity(data, spec, train)})
    return jobs


def finished(job: dict[str, Any]) -> dict[str, Any] | None:
    """The job's ``dose_run.json`` when it holds the job's configuration, else ``None``."""
    record = _read(Path(job["dir"]) / RESULT)
    return record if record and record.get("config") == job["config"] else None


def train_job(job: dict[str, Any], resume: bool = False) -> dict[str, Any]:
    """Train and evaluate one job (or return its finished record, ``reused: true``); ``resume``: continue an
    unfinished run of the same configuration from its ``last.pt``."""
    if (done := finished(job)) is not None:
        return {**done, "reused": True}
    from pns_plugin.apps.demo import _register_control
    from pns_plugin.engine.run import run_training

    _register_control()
    folder, started = Path(job["dir"]), _read(Path(job["dir"]) / STARTED)
    resuming = bool(resume and started and started.get("config") == job["config"] and (folder / "last.pt").is_file())
    if not resuming:
        _write(folder / STARTED, {"config": job["config"], "started": time.strftime("%Y-%m-%d %H:%M:%S")})
    t0 = time.perf_counter()
    res = run_training(job["data"], job["spec"], job["train"], folder, ks=KS, resume=resuming)
    record = {"config": job["config"], "p": job["p"], "seed": job["seed"], "row": job["row"], "eval": res["eval"],
              "wall_s": round(time.perf_counter() - t0, 1), "resumed": resuming}
    _write(folder / RESULT, record)
    return {**record, "reused": False}


def probe_world(data, folder: Path) -> dict[str, Any]:
    """The probe's numbers (vertex form) on ``data``'s test split, cached in ``folder``."""
    config, cached = _identity(data), _read(folder / PROBE)
    if cached is not None and cached.get("config") == config:
        return cached["probe"]
    from pns_plugin.engine.probe import PREDECESSOR_THRESHOLD, probe

    t0 = time.perf_counter()
    form = probe(data, "test", forms=("vertices",)).forms["vertices"]
    summary = {**{k: form[k] for k in PROBE_KEYS}, "d_star_median": form["d_star"]["q50"],
               "excess_1m": form["under_threshold"][f"{PREDECESSOR_THRESHOLD:g}"]["excess"],
               "wall_s": round(time.perf_counter() - t0, 1)}
    _write(folder / PROBE, {"config": config, "probe": summary})
    return summary


def comparisons(rows) -> list[tuple[str, str, str]]:
    """``(comparison, treatment row, baseline row)``: each PnS row run against each baseline row run."""
    return [(f"{LABELS[t]} vs {LABELS[b]}", t, b) for b in BASELINES if b in rows for t in rows if t in FORMS]


def effects(runs: dict, probs, seeds, rows) -> list[dict[str, Any]]:
    """Per p, comparison and metric: the effect paired over ``seeds`` (``runs[(p, seed, row)]["eval"]``, >= 3 seeds:
    :class:`~pns_plugin.experiments.stats.InsufficientSeeds` otherwise), as an ``effects.json`` entry plus p and n."""
    out = []
    for p in probs:
        for name, treat, base in comparisons(rows):
            for metric in METRICS:
                b = [runs[(p, s, base)]["eval"][metric] for s in seeds]
                t = [runs[(p, s, treat)]["eval"][metric] for s in seeds]
                entry = effect_entry("dose", name, f"world test, no_predecessor_prob {p:g}", metric, FORMS[treat],
                                     seeds, b, t, None, "decrease")
                out.append({"p": p, "n": len(seeds), "per_seed_percent": relative_changes(b, t), **entry})
    return out


def sweep(cfg, probs, seeds, rows, work: Path, jobs: int = 2, resume: bool = False) -> dict[str, Any]:
    """Probe every (p, seed) world, train every job (``jobs`` spawned processes; 0: here), return the payload."""
    t0, todo = time.perf_counter(), plan(cfg, probs, seeds, rows, work)
    probes = {(j["p"], j["seed"]): probe_world(j["data"], Path(j["dir"]).parent) for j in todo if j["row"] == rows[0]}
    print(f"pns reproduce dose: {len(todo)} runs ({len(probs)} values x {len(seeds)} seeds x {len(rows)} arms), "
          f"{sum(finished(j) is not None for j in todo)} already finished; {jobs or 1} process(es)", flush=True)
    todo.sort(  # value by value as given (a complete value's comparisons come early), slower PnS runs first
        key=lambda j: (probs.index(j["p"]), j["spec"].pns is None, j["spec"].backbone != "gatraj"))
    results = {}

    def done(key, r):
        results[key] = r
        how = "reused" if r["reused"] else f"{r['wall_s']:.0f} s" + (", resumed" if r["resumed"] else "")
        print(f"  p {key[0]:g} seed {key[1]} {key[2]}: minFDE_20 {r['eval']['minFDE_20']:.4f} ({how})", flush=True)

    if jobs <= 0:
        for j in todo:
            done((j["p"], j["seed"], j["row"]), train_job(j, resume))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(train_job, j, resume): (j["p"], j["seed"], j["row"]) for j in todo}
            for future in as_completed(futures):  # a failure is raised once the queued runs are done (kept)
                done(futures[future], future.result())
    probe_out = {}
    for p in probs:
        per = [probes[(p, s)] for s in seeds]
        probe_out[f"{p:g}"] = {"per_seed": dict(zip(map(str, seeds), per)), "verdicts": [v["verdict"] for v in per],
                               "p_real_below_null_mean": statistics.fmean(v["p_real_below_null"] for v in per),
                               "ci95_envelope": [min(v["p_ci95"][0] for v in per), max(v["p_ci95"][1] for v in per)]}
    run_out = {f"{p:g}": {row: {str(s): {k: v for k, v in results[(p, s, row)].items() if k != "config"}
                                for s in seeds} for row in rows} for p in probs}
    budget = {**{k: getattr(cfg, k) for k in ("scenes", "epochs", "batch_size", "hidden_dim", "lr", "loss_weight")},
              "test_scenes": cfg.test_scenes or max(1, cfg.scenes // 5), "threads": cfg.threads, "processes": jobs,
              "wall_s": round(time.perf_counter() - t0, 1), "trained_here_s": round(sum(
                  r["wall_s"] for r in results.values() if not r["reused"]), 1)}
    return {"probs": list(probs), "seeds": list(seeds), "rows": {r: ROWS[r] for r in rows}, "probe": probe_out,
            "runs": run_out, "effects": effects(results, probs, seeds, rows), "budget": budget,
            "world": "the demo's world (pns_plugin.apps.demo.DEMO_WORLD) with no_predecessor_prob = p; the world, "
                     "the initialisation and the batch order follow the seed"}


def _cell(e: dict[str, Any]) -> str:
    return f"{e['relative_change_mean']:+.1f} % [{e['ci95'][0]:+.1f}, {e['ci95'][1]:+.1f}] {e['verdict']}"


def markdown(payload: dict[str, Any]) -> str:
    """``dose_response.md``: the header (command, seeds, commit, machine) and one table per metric."""
    names = [c for c, _, _ in comparisons(payload["rows"])]
    prov, m, b = payload["provenance"], payload["machine"], payload["budget"]
    lines = ["# Does the probe predict the gain? PnS effects against the world's no_predecessor_prob", "",
             f"- command: `{payload['command']}`; seeds {payload['seeds']}; arms: "
             + ", ".join(payload["rows"].values()),
             f"- commit: {prov['commit']} ({'clean tree' if prov['tree_clean'] else 'DIRTY tree'}); machine: "
             f"{m['cpu']} ({m['cpu_count']} cores), {m['platform']}, torch {m['torch_version']}",
             f"- {payload['world']}", "- budget (DemoConfig's defaults; loss_weight: the extended form's, the "
             "paper form's is the paper's 0.5): "
             + ", ".join(f"{k} {v}" for k, v in b.items()), "",
             "Probe: P(real d* < null d*), vertex form, mean over the seeds' test worlds [lowest, highest 95 % CI "
             "bound], verdict per seed; CV-Eq.8 / the paper form's trained tracer: top-1 against the Eq. 8 labels. "
             "Effects: treatment vs baseline, mean over seeds [95 % paired t CI], verdict against 'decrease'.", ""]
    for metric in METRICS:
        lines += [f"**{metric}**", "", "| no_predecessor_prob | P(real < null) | verdicts | CV-Eq.8 / tracer | "
                  + " | ".join(names) + " |", "|---|---|---|---|" + "---|" * len(names)]
        for p in sorted(payload["probs"], reverse=True):  # from no predecessors to the most
            pr = payload["probe"][f"{p:g}"]
            cv = statistics.fmean(v["tracers"]["cv_eq8"] for v in pr["per_seed"].values())
            acc = [r["eval"].get("pns_top1_acc") for r in payload["runs"][f"{p:g}"].get("paper", {}).values()]
            acc_s = f"{statistics.fmean(acc):.3f}" if acc and None not in acc else "-"
            cells = [_cell(e) for n in names for e in payload["effects"]
                     if (e["p"], e["comparison"], e["metric"]) == (p, n, metric)]
            lo, hi = pr["ci95_envelope"]
            lines.append(f"| {p:g} | {pr['p_real_below_null_mean']:.3f} [{lo:.3f}, {hi:.3f}] | "
                         f"{', '.join(pr['verdicts'])} | {cv:.3f} / {acc_s} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def figure(payload: dict[str, Any], path: Path) -> str:
    """``dose_response.png``: effect (CI bars) against p (left) and against P(real < null) (right), per metric."""
    from pns_plugin.apps.viz import _pyplot, save_figure

    fig, axes = _pyplot().subplots(len(METRICS), 2, figsize=(11, 4 * len(METRICS)), squeeze=False)
    names = [c for c, _, _ in comparisons(payload["rows"])]
    for i, metric in enumerate(METRICS):
        for j, ax in enumerate(axes[i]):
            for k, name in enumerate(names):
                es = [e for e in payload["effects"] if (e["comparison"], e["metric"]) == (name, metric)]
                xs = [payload["probe"][f"{e['p']:g}"]["p_real_below_null_mean"] if j else e["p"] for e in es]
                xs = [x + (k - (len(names) - 1) / 2) * (0.002 if j else 0.012) for x in xs]  # side by side
                ys = [e["relative_change_mean"] for e in es]
                err = [[y - e["ci95"][0] for y, e in zip(ys, es)], [e["ci95"][1] - y for y, e in zip(ys, es)]]
                ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=name)
            ax.axhline(0.0, color="#999999", lw=0.8)
            ax.set_xlabel("probe: P(real d* < null d*), mean over seeds" if j else
                          "no_predecessor_prob p (1.0: no predecessors)")
            ax.set_ylabel(f"{metric} change vs baseline (%), 95 % CI")
            ax.legend(fontsize=7)
    prov = payload["provenance"]
    fig.suptitle(f"pns reproduce dose: PnS effect vs predecessor structure (seeds {payload['seeds']}, "
                 f"{prov['commit'][:10]}{'' if prov['tree_clean'] else ' DIRTY'}, {payload['machine']['cpu']})")
    fig.tight_layout()
    return save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pns reproduce dose", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds (>= 3: the paired CIs)")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:1 ...")
    p.add_argument("--out", default="", help="results folder (default: reproductions/results/dose_response, or "
                                             "runs/reproductions/smoke/dose_response with --smoke)")
    p.add_argument("--smoke", action="store_true", help="every code path in seconds on a tiny world (CI)")
    p.add_argument("--allow-dirty", action="store_true", help="write results from a dirty tree (stamped in them)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process (0: torch's default)")
    p.add_argument("--probs", type=float, nargs="+", default=list(DEFAULT_PROBS),
                   help="no_predecessor_prob values (default 1.0 0.7 0.4 0.1, the demo world's)")
    p.add_argument("--rows", nargs="+", default=list(DEFAULT_ROWS), choices=list(ROWS), help="arms to run")
    p.add_argument("--jobs", type=int, default=2, help="training processes (0: one after the other, here)")
    p.add_argument("--resume", action="store_true", help="continue interrupted runs from their last.pt")
    p.add_argument("--work-dir", default=None, help="run folders (default runs/reproductions/dose_response)")
    return p


def main(argv: list[str] | None = None) -> int:
    from pns_plugin.apps.demo import ABLATION_SMOKE, DemoConfig
    from pns_plugin.core.errors import ConfigError
    from pns_plugin.engine.environment import run_environment
    from pns_plugin.experiments.provenance import stamp

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    state = check_tree(args)
    probs, rows, seeds = (list(dict.fromkeys(v)) for v in (args.probs, args.rows, args.seeds))
    if not all(0.0 <= p <= 1.0 for p in probs) or args.jobs < 0 or min(seeds) < 0 or len(seeds) < MIN_SEEDS:
        raise ConfigError(f"pns reproduce dose: --probs must lie in [0, 1] (got {probs}), --jobs >= 0, and "
                          f"--seeds >= 0, at least {MIN_SEEDS} of them for the paired CIs (got {seeds})")
    if not comparisons(rows):
        raise ConfigError(f"pns reproduce dose: --rows needs a baseline ({', '.join(BASELINES)}) and a PnS arm "
                          f"({', '.join(FORMS)}), got {rows}")
    out = Path(args.out or (DEFAULT_WORK / "smoke" / "dose_response" if args.smoke else OUT))
    work = Path(args.work_dir or DEFAULT_WORK / ("dose_response_smoke" if args.smoke else "dose_response"))
    cfg = DemoConfig(out=str(work), device=args.device, progress=False, threads=max(args.threads, 1),
                     **(ABLATION_SMOKE if args.smoke else {}))
    payload = sweep(cfg, probs, seeds, rows, work, args.jobs, args.resume)
    machine = {k: v for k, v in run_environment().items() if k in ("cpu", "cpu_count", "platform", "torch_version")}
    payload = {"what": "does the probe predict the gain? (issue 36, item 7)", "command": "pns reproduce dose "
               + " ".join(portable_argv(argv)), "provenance": stamp(state, args.allow_dirty, args.smoke),
               "machine": machine, **payload}
    _write(out / "dose_response.json", payload)
    _write(out / "dose_response.md", markdown(payload))
    figure(payload, out / "dose_response.png")
    print(markdown(payload) + f"\nwrote {out / 'dose_response.json'}, dose_response.md, dose_response.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
