"""``pns reproduce campaign``: Table 1 at full budget as concurrent, resumable processes sharing one device.

The plan: every ETH/UCY split (``--subsets``, default all five) × {published GATraj, GATraj+PnS paper
form, GATraj+PnS extended form} (``--with-fixed`` adds our fixed-attention GATraj) × ``--seeds``
(default 0 1 2), each trained with GATraj's published schedule (1,000 epochs, batch 32, all steps;
``--epochs`` etc. override it). Every run is one ``pns train`` command (on its card) executed by
:func:`~pns_reproductions.run_cache.run_once` in a pool of ``--jobs`` spawned processes that share the
device (one CUDA context each); the longest splits start first. An interrupted campaign resumes each
run from its last checkpoint when started again with the same flags. When every run is done, the
campaign writes the same results files as ``pns reproduce 1`` and ``pns reproduce 3`` (``table1``,
``table3``, ``effects.json``) from those runs, without training anything again.

``--smoke`` runs the whole plan on the CPU in seconds (one epoch of one step, a tiny generated world
standing in for each split: it tests the machinery, never the science).
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Any

from pns_reproductions import run_cache
from pns_reproductions.budgets import resolve_budget, train_config
from pns_reproductions.flags import parse_args

__all__ = ["build_parser", "plan_jobs", "main"]

#: Splits by test-set size, largest first (univ's test scene has ~24,000 agent windows).
_SIZE_ORDER = ("univ", "zara2", "eth", "zara1", "hotel")


def build_parser():
    from pns_reproductions.table1 import build_parser as table1_parser

    p = table1_parser()
    p.prog = "pns reproduce campaign"
    p.description = __doc__.splitlines()[0]
    p.add_argument("--jobs", type=int, default=2,
                   help="concurrent training processes sharing the device (default 2; on a GPU, as many as fit "
                        "its memory, e.g. 8-15 for GATraj)")
    return p


def _argv(argv: list[str]) -> list[str]:
    """The campaign's arguments with its defaults made explicit (and ``--jobs`` removed) for the table scripts."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--jobs":
            skip = True
            continue
        if a.startswith("--jobs="):
            continue
        out.append(a)
    if "--seeds" not in out:
        out += ["--seeds", "0", "1", "2"]
    if "--subsets" not in out:
        out += ["--subsets", "all"]
    if "--smoke" in out:
        if "--world-standin" not in out:
            out.append("--world-standin")
        if "--max-steps-per-epoch" not in out:  # one step per run: the plan's machinery, in seconds
            out += ["--max-steps-per-epoch", "1"]
    elif "--paper-budget" not in out:
        out.append("--paper-budget")
    return out


def plan_jobs(args) -> list[dict[str, Any]]:
    """Every run of the campaign: ``{"label", "subset", "seed", "run": (data, spec, cfg, ks, work_dir, reuse,
    rule, split)}``, the largest splits and the PnS runs first."""
    from pns_reproductions import table1

    budget = resolve_budget(args, "gatraj", table1.DEFAULT_BUDGET)
    subsets = table1.selected_subsets(args)
    models = table1.selected_models(args)
    jobs = []
    for model, subset in table1.plan(args, budget, subsets, models):
        data = table1.eth_spec(args, subset, budget)
        spec = table1.gatraj_spec(model)
        for seed in args.seeds:
            cfg = train_config("gatraj", budget, seed, args.device, False)
            jobs.append({"label": model.label, "subset": subset, "seed": seed, "form": model.form,
                         "run": (replace(data, seed=seed), spec, cfg, table1.KS, args.work_dir, args.reuse,
                                 "per_agent", "test")})
    order = {s: i for i, s in enumerate(_SIZE_ORDER)}
    jobs.sort(key=lambda j: (order.get(j["subset"], len(order)), j["form"] is None, j["seed"]))
    return jobs


def _job(run: tuple, threads: int, code: dict[str, Any]) -> dict[str, Any]:
    """One run in a worker process (top level, so a spawned process can import it)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    run_cache._CODE.update(code)  # the code version the campaign started with (its key of every run)
    return run_cache.run_once(*run)


def run_jobs(jobs: list[dict[str, Any]], workers: int, threads: int) -> list[dict[str, Any]]:
    """Run every job (``workers`` spawned processes, ``0``: here) and make each record reusable in this process."""
    code_version, clean = run_cache._code()
    code = {"version": code_version, "clean": clean}
    records: list[dict[str, Any] | None] = [None] * len(jobs)
    t0 = time.perf_counter()
    if workers <= 0:
        for i, job in enumerate(jobs):
            records[i] = run_cache.run_once(*job["run"])
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_job, job["run"], threads, code): i for i, job in enumerate(jobs)}
            for n, future in enumerate(as_completed(futures), 1):
                i = futures[future]
                records[i] = future.result()
                job, rec = jobs[i], records[i]
                state = "reused" if rec.get("reused") else ("resumed" if rec.get("resumed") else "trained")
                print(f"  [{n}/{len(jobs)} {time.perf_counter() - t0:6.0f} s] {job['label']} [{job['subset']}] "
                      f"seed {job['seed']}: minADE_20 {rec['eval'].get('minADE_20', float('nan')):.3f} ({state})",
                      flush=True)
    for rec in records:
        run_cache.remember(rec)
    return records  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> int:
    from pns_reproductions import table1, table3

    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(build_parser(), _argv(argv))
    jobs = plan_jobs(args)
    print(f"campaign: {len(jobs)} runs ({len(set(j['subset'] for j in jobs))} splits x "
          f"{len(set(j['label'] for j in jobs))} configurations x {len(args.seeds)} seeds) in {args.jobs} "
          f"process(es) on {args.device}", flush=True)
    t0 = time.perf_counter()
    run_jobs(jobs, args.jobs, args.threads)
    print(f"campaign: all runs done in {time.perf_counter() - t0:.0f} s; writing the results files", flush=True)
    table_argv = _argv(argv)
    rc = table1.main(table_argv)
    rc = table3.main(table_argv, allow_unknown=True) or rc
    return int(rc)


if __name__ == "__main__":
    sys.exit(main())
