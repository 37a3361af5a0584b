"""Run every benchmark (each in its own process), then write the summary and the Performance section.

    python -m benchmarks.run_all                 # default run (~12-15 min on 2 shared cores)
    python -m benchmarks.run_all --smoke         # seconds per benchmark (what the smoke test runs)
    python -m benchmarks.run_all --only latency,label_building
    python -m benchmarks.run_all --summary-only  # rebuild summary + README snippet from existing JSON

Writes ``<out>/<benchmark>.{json,md}`` (by the benchmarks), ``<out>/summary.{json,md}`` (every
target with its value and verdict, per thread setting) and ``<out>/README_performance.md`` (the
"Performance" section of ``docs/performance.md``, :func:`benchmarks.readme.performance_section` of
``summary.json``); with the default ``--out`` it also rewrites that section of ``docs/performance.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks import common
from benchmarks.readme import performance_section, write_readme

BENCHMARKS = ("latency", "scaling", "training_throughput", "label_building", "pipeline_timings", "training_profile",
              "training_steps")  # training_profile before training_steps: its reading explains the misses


def run(name: str, args: argparse.Namespace, extra: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", f"benchmarks.{name}", "--out", str(args.out), *extra]
    if args.smoke:
        cmd.append("--smoke")
    if args.threads:
        cmd += ["--threads", args.threads]
    if args.data_root:
        cmd += ["--data-root", args.data_root]
    print(f"[run_all] {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=common.REPO_ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = (proc.stdout + proc.stderr)[-2000:]
    print(f"[run_all] {name}: exit {proc.returncode} in {wall:.1f} s", flush=True)
    if proc.returncode:
        print(tail, flush=True)
    shown = [str(Path(c).resolve().relative_to(common.REPO_ROOT)) if c == str(args.out) and _inside(c) else c
             for c in cmd[3:]]
    return {"command": " ".join(["python", "-m", f"benchmarks.{name}", *shown]), "returncode": proc.returncode,
            "wall_time_s": wall, **({"output_tail": tail} if proc.returncode else {})}


def _inside(path: str) -> bool:
    try:
        Path(path).resolve().relative_to(common.REPO_ROOT)
        return True
    except ValueError:
        return False


def _load(out: Path, name: str) -> dict[str, Any] | None:
    path = out / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


#: Old targets retired by issue 38, with the reason: ``(benchmark, start of the target's name) → reason``. They stay
#: in their benchmark's files; the summary lists them apart and judges nothing on them.
RETIRED: dict[tuple[str, str], str] = {
    ("latency", "LAformer+HD / LAformer+PnS speed-up"): (
        "rewards being slower: a slower PnS would meet it better (the paper's ratio describes its own code; "
        "what we want is PnS cheap next to its backbone, the per-form targets of training_steps)"),
    ("training_throughput", "GATraj+PnS / GATraj training step time"): (
        "superseded by training_steps: measured at batch 32 with the extended form only; the records train at "
        "batch 16 in both forms, judged there against the issue's 1.3x (paper) and 1.15x (extended)"),
    ("training_throughput", "GATraj+PnS compiled / eager training step"): (
        "superseded by training_steps' compiled / eager <= 0.9 for GATraj+PnS and LAformer+PnS at 1 and 2 "
        "threads, with graph breaks and recompiles named"),
}


def _retired(benchmark: str, target: str) -> str | None:
    return next((why for (b, start), why in RETIRED.items() if b == benchmark and target.startswith(start)), None)


def _training_steps_extract(res: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the Performance section shows of ``training_steps.json``: step medians, ratios, roofline, runs/h."""
    if not res:
        return None
    steps = {threads: {arm: m["median_ms"] for g in r["groups"].values() for arm, m in g["models"].items()}
             for threads, r in (res.get("steps") or {}).items()}
    ratios = {threads: {k: v["paired_median_ratio"] for k, v in r.items()} for threads, r in res["ratios"].items()}
    peak = {threads: m["peak_gflops"] for threads, m in (res.get("matmul") or {}).items()}
    return {"steps_median_ms": steps, "ratios": ratios, "matmul_peak_gflops": peak, "roofline": res.get("roofline"),
            "runs_per_hour": res.get("runs_per_hour"), "packed_numerics": res.get("packed_numerics"),
            "commit": (res.get("environment") or [{}])[0].get("git_commit"),
            "load": [res.get("load_start"), res.get("load_end")]}


def summary(out: Path, runs: dict[str, Any]) -> dict[str, Any]:
    results = {name: _load(out, name) for name in BENCHMARKS}
    targets, retired = [], []
    for name, res in results.items():
        for t in (res or {}).get("targets", []):
            why = _retired(name, t["target"])
            if why:
                retired.append({"benchmark": name, **t, "retired": why})
            else:
                targets.append({"benchmark": name, **t})
    commits = {name: {"commit": (res["environment"][0] if isinstance(res["environment"], list) else
                                 res["environment"]).get("git_commit"),
                      "dirty": bool((res["environment"][0] if isinstance(res["environment"], list) else
                                     res["environment"]).get("git_dirty_files"))}
               for name, res in results.items() if res and res.get("environment")}
    payload = {"runs": runs, "targets": targets, "retired_targets": retired, "commits": commits,
               "training_steps": _training_steps_extract(results.get("training_steps")),
               "environment": next((r["environment"] for r in results.values() if r), None)}
    lines = ["# Benchmark summary", ""]
    if payload["environment"]:
        lines += [common.env_markdown(payload["environment"]), ""]
    if runs:
        lines.append(common.md_table(["benchmark", "command", "exit", "wall s"],
                                     [[n, f"`{r['command']}`", str(r["returncode"]), r["wall_time_s"]]
                                      for n, r in runs.items()], digits=1))
        lines.append("")
    lines.append(common.md_table(
        ["benchmark", "target", "threads", "threshold", "value", "met"],
        [[t["benchmark"], t["target"], str(t.get("threads")), t["threshold"],
          t["value"] if t["value"] is not None else "–", "yes" if t["met"] else "**no**"] for t in targets], digits=3))
    if retired:
        lines += ["", "## Retired targets (not judged; the reason)", ""]
        lines += [f"- {t['benchmark']}: {t['target']} ({t.get('threads')}): {t['value']} vs {t['threshold']} — "
                  f"{t['retired']}" for t in retired]
    missed = [t for t in targets if not t["met"]]
    if missed:
        lines += ["", "## Missed targets, with what was measured", ""]
        lines += [f"- {t['benchmark']}: {t['target']} ({t.get('threads')}): {t['value']} vs {t['threshold']}"
                  + (f"; {t['note']}" if t.get("note") else "") for t in missed]
        lines += ["", "Profiles: `latency.md` (where PnS's time goes, top operators), `training_throughput.md` "
                  "(top operators of the step before and after issue 12), `label_building.md`, "
                  "`training_profile.md` (where a training step of each PnS form goes), `training_steps.md`."]
    common.write_results("summary", payload, "\n".join(lines), out)
    (out / "README_performance.md").write_text(performance_section(json.loads((out / "summary.json").read_text())))
    return payload


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(BENCHMARKS)}")
    p.add_argument("--threads", default=None, help="passed to every benchmark (default: 1 and torch's default)")
    p.add_argument("--out", type=Path, default=common.RESULTS_DIR)
    p.add_argument("--data-root", default=None)
    p.add_argument("--summary-only", action="store_true", help="only rebuild summary.* and README_performance.md")
    p.add_argument("--no-readme", action="store_true",
                   help="leave docs/performance.md alone (it is regenerated only from the committed results folder)")
    args = p.parse_args(argv)
    names = args.only.split(",") if args.only else list(BENCHMARKS)
    unknown = set(names) - set(BENCHMARKS)
    if unknown:
        raise SystemExit(f"unknown benchmark(s) {sorted(unknown)}; choose from {BENCHMARKS}")
    runs = {}
    if not args.summary_only:
        for name in names:
            runs[name] = run(name, args, [])
    previous = _load(args.out, "summary")
    if previous and args.summary_only:
        runs = previous.get("runs", {})
    elif previous and args.only:  # the other benchmarks' files are the earlier runs': keep their records
        runs = {**previous.get("runs", {}), **runs}
    t_total = sum(r["wall_time_s"] for r in runs.values()) if runs else 0.0
    payload = summary(args.out, runs)
    if not args.no_readme and Path(args.out).resolve() == common.RESULTS_DIR.resolve():
        write_readme(args.out / "summary.json")
    print((args.out / "summary.md").read_text())
    print((args.out / "README_performance.md").read_text())
    if runs and not args.summary_only:
        print(f"[run_all] benchmarks took {t_total / 60:.1f} min in all", flush=True)
    failed = [n for n, r in runs.items() if r["returncode"]]
    if failed:
        raise SystemExit(f"benchmark(s) failed: {failed}")
    return payload


if __name__ == "__main__":
    main()
