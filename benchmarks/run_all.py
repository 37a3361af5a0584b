"""Run every benchmark (each in its own process), then write the summary and the README snippet.

    python -m benchmarks.run_all                 # default run (~12-15 min on 2 shared cores)
    python -m benchmarks.run_all --smoke         # seconds per benchmark (what the smoke test runs)
    python -m benchmarks.run_all --only latency,label_building
    python -m benchmarks.run_all --summary-only  # rebuild summary + README snippet from existing JSON

Writes ``<out>/<benchmark>.{json,md}`` (by the benchmarks), ``<out>/summary.{json,md}`` (every
target with its value and verdict, per thread setting) and ``<out>/README_performance.md`` (the
short "Performance" section for the top-level README, with the headline thread setting).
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

BENCHMARKS = ("latency", "scaling", "training_throughput", "label_building")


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


def _ratio(cell: dict, pair: str) -> float:
    return cell["ratios"][pair]["paired_median_ratio"]


def performance_snippet(results: dict[str, dict]) -> str:
    """The README's "Performance" section (≤ 15 lines), from the benchmark JSON files."""
    lines = ["## Performance", ""]
    lat, sca, trn, lab = (results.get(n) for n in BENCHMARKS)
    env = next((r["environment"][0] for r in results.values() if r), {})
    head = "threads=1"
    lines.append(f"CPU, `torch.set_num_threads(1)` (headline; 2 threads on the shared 2-core box are erratic, see "
                 f"`benchmarks/results/`), {env.get('cpu_model', '?')}, torch {env.get('torch', '?')}; ratios are "
                 "medians of per-round ratios of interleaved runs. `python -m benchmarks.run_all` reproduces them.")
    lines.append("")
    if lat and head in lat["results"]:
        r = lat["results"][head]
        g = r.get("gatraj", {})
        lf = r.get("laformer", {})
        if g:
            lines.append("- GATraj+PnS / GATraj inference (zara2 scenes): " + ", ".join(
                f"{_ratio(c, 'GATraj+PnS / GATraj'):.2f}× at {k.replace('B=', 'B = ')}" for k, c in g.items()))
        if lf:
            lines.append("- LAformer+PnS / LAformer (Argoverse 2): " + ", ".join(
                f"{_ratio(c, 'LAformer+PnS / LAformer'):.2f}× at {k.replace('B=', 'B = ')}" for k, c in lf.items()))
            sp = [f"{_ratio(lf[k], 'LAformer+HD / LAformer+PnS'):.1f}× at {k.replace('B=', 'B = ')}"
                  for k in ("B=12", "B=32") if k in lf]
            p = lat["parameters"].get("LAformer+PnS", {}).get("total", 0)
            lines.append(f"- LAformer+HD / LAformer+PnS time: {', '.join(sp)} (paper: 3.7×, 2.3×); LAformer+PnS has "
                         f"{p:,} parameters (paper: 377K).")
    if sca and head in sca["results"]:
        rows = {x["agents"]: x for x in sca["results"][head]}
        if 1000 in rows and 10000 in rows and "time" in rows[10000].get("pns_module", {}):
            a, b = rows[1000], rows[10000]
            t = b["pns_module"]["time"]["median_ms"] / a["pns_module"]["time"]["median_ms"]
            lines.append(f"- One crowd scene (0.5 person/m²), 1,000 → 10,000 agents: PnS module time ×{t:.1f} for "
                         f"×{b['pairs'] / a['pairs']:.1f} pairs; peak memory at 10,000 agents "
                         f"{b['pns_module']['peak_mb'] / 1024:.2f} GB (process).")
    if trn and head in trn["results"]:
        r = trn["results"][head]
        m = r["models"]
        step = r["step_ratio"]["paired_median_ratio"]
        lines.append(f"- Training (zara2, 32 scenes/step): GATraj+PnS step {step:.2f}× "
                     f"GATraj's, data loading {100 * m['GATraj+PnS']['data_share']:.1f} % of the iteration, labels "
                     f"{100 * m['GATraj+PnS'].get('label_share_of_step', 0):.1f} % of the step.")
    if lab and head in lab["results"]:
        sp = ", ".join(f"{r['speedup']:.0f}× ({name})" for name, r in lab["results"][head].items())
        lines.append(f"- Label building vs a plain-Python loop: {sp}.")
    missed = [t["target"] for r in results.values() if r for t in r.get("targets", [])
              if not t["met"] and t.get("threads") in (head, None)]
    if missed:
        lines += ["", f"Targets missed at 1 thread: {len(missed)} of "
                  f"{sum(1 for r in results.values() if r for t in r['targets'] if t.get('threads') in (head, None))}"
                  " (see `benchmarks/results/summary.md`; profiles in `latency.md`)."]
    return "\n".join(lines[:15]).rstrip() + "\n"


def summary(out: Path, runs: dict[str, Any]) -> dict[str, Any]:
    results = {name: _load(out, name) for name in BENCHMARKS}
    targets = []
    for name, res in results.items():
        for t in (res or {}).get("targets", []):
            targets.append({"benchmark": name, **t})
    payload = {"runs": runs, "targets": targets,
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
    common.write_results("summary", payload, "\n".join(lines), out)
    (out / "README_performance.md").write_text(performance_snippet(results))
    return payload


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(BENCHMARKS)}")
    p.add_argument("--threads", default=None, help="passed to every benchmark (default: 1 and torch's default)")
    p.add_argument("--out", type=Path, default=common.RESULTS_DIR)
    p.add_argument("--data-root", default=None)
    p.add_argument("--summary-only", action="store_true", help="only rebuild summary.* and README_performance.md")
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
    payload = summary(args.out, runs)
    print((args.out / "summary.md").read_text())
    print((args.out / "README_performance.md").read_text())
    failed = [n for n, r in runs.items() if r["returncode"]]
    if failed:
        raise SystemExit(f"benchmark(s) failed: {failed}")
    return payload


if __name__ == "__main__":
    main()
