"""The "## Performance" section of ``docs/performance.md`` (linked from the README's first screen), generated
from ``benchmarks/results/summary.json`` alone.

    python -m benchmarks.readme            # rewrite the section of docs/performance.md from summary.json
    python -m benchmarks.readme --check    # exit 1 when docs/performance.md differs from what summary.json gives

``python -m benchmarks.run_all`` calls :func:`write_readme` after writing the summary;
``tests/test_benchmarks_smoke.py`` checks that the committed page matches the committed summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from benchmarks.common import REPO_ROOT, RESULTS_DIR

__all__ = ["performance_section", "replace_section", "write_readme", "HEADING"]

HEADING = "## Performance"
#: The page that holds the section (it moved out of README.md with the README's long sections).
README = REPO_ROOT / "docs" / "performance.md"
HEADLINE = ("threads=1", None)


def _value(t: dict[str, Any]) -> str:
    v = t.get("value")
    if v is None:
        text = t.get("note") or "not measured"
    elif isinstance(v, bool):
        text = str(v)
    elif isinstance(v, int):
        text = f"{v:,}"
    elif isinstance(v, float) and math.isfinite(v):
        text = f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}" if abs(v) >= 1 else f"{v:.3f}"
    else:
        text = str(v)
    if t.get("judged_on"):
        text += f" ({t['judged_on']})"
    return text


def performance_section(summary: dict[str, Any]) -> str:
    """The Markdown of the section (heading included, ending with a newline) from a ``summary.json`` payload."""
    env = summary.get("environment") or [{}]
    env = env[0] if isinstance(env, list) else env
    runs = summary.get("runs") or {}
    wall = sum(r.get("wall_time_s") or 0.0 for r in runs.values())
    commit = (env.get("git_commit") or "?")[:7]
    dirty = " with uncommitted changes" if env.get("git_dirty_files") else ""
    device = env.get("cuda_device") or env.get("cpu_model", "?")
    lines = [HEADING, "",
             "<!-- generated from benchmarks/results/summary.json by benchmarks/readme.py "
             "(python -m benchmarks.run_all); do not edit by hand -->", "",
             f"Measured at commit `{commit}`{dirty} on {device} ({env.get('device', 'cpu')}), torch "
             f"{env.get('torch', '?')}, one intra-op thread (`torch.set_num_threads(1)`; 2 threads on the shared "
             "2-core machine are erratic, they are in `benchmarks/results/`; `training_steps` judges issue 38's "
             "targets at both, each row says which). Ratios are medians of per-round "
             "ratios of interleaved runs."
             + (f" `python -m benchmarks.run_all` reproduces them ({wall / 60:.0f} min here)." if wall else ""), ""]
    commits = summary.get("commits") or {}
    if len({c.get("commit") for c in commits.values()}) > 1:
        lines += ["The benchmarks' files come from more than one commit: "
                  + ", ".join(f"{name} `{(c.get('commit') or '?')[:7]}`" + (" (uncommitted changes)" if c.get("dirty")
                                                                            else "")
                              for name, c in commits.items()) + ".", ""]
    lines += ["| benchmark | target | threshold | measured | met |", "|---|---|---|---|---|"]
    # training_steps' targets are judged at both thread settings (issue 38), the others at the headline one
    targets = [t for t in summary.get("targets", []) if t.get("threads") in HEADLINE
               or t.get("benchmark") == "training_steps"]
    for t in targets:
        where = f" ({t['threads'].replace('=', ' ')})" if t.get("benchmark") == "training_steps" else ""
        lines.append(f"| {t.get('benchmark', '')} | {t['target']}{where} | {t['threshold']} | {_value(t)} | "
                     f"{'yes' if t['met'] else '**no**'} |")
    missed = sum(1 for t in targets if not t["met"])
    lines += ["", f"{missed} of {len(targets)} targets missed" + (
        "; `benchmarks/results/summary.md` says why for each, with the profiles in the benchmarks' files."
        if missed else "."), ""]
    retired = summary.get("retired_targets") or []
    if retired:
        lines += ["Retired targets (still measured, no longer judged):", ""]
        seen = set()
        for t in retired:
            if (t["benchmark"], t["target"]) not in seen and t.get("threads") in HEADLINE:
                seen.add((t["benchmark"], t["target"]))
                lines.append(f"- {t['benchmark']}: {t['target']} ({t['threshold']}; measured {_value(t)}): "
                             f"{t['retired']}")
        lines.append("")
    lines += _training_steps_lines(summary.get("training_steps"))
    return "\n".join(lines)


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.{digits}g}"
    return str(v)


def _training_steps_lines(ts: dict[str, Any] | None) -> list[str]:
    """The training-step table (step medians and ratios per arm), the roofline table and the runs per hour."""
    if not ts:
        return []
    lines = [f"### Training steps (`training_steps`, commit `{(ts.get('commit') or '?')[:7]}`, batch 16, eager; "
             f"load average {ts['load'][0]} at start, {ts['load'][1]} at end: a shared machine)", ""]
    threads = list(ts["steps_median_ms"])
    head = ["arm"] + [f"ms, {t}" for t in threads] + [f"/ backbone, {t}" for t in threads]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for arm in ts["steps_median_ms"][threads[0]]:
        case = arm.split("/")[0]
        ratio = [ts["ratios"][t].get(f"{arm} / {case}/backbone") for t in threads]
        lines.append("| " + " | ".join([arm, *[_fmt(ts["steps_median_ms"][t].get(arm)) for t in threads],
                                        *[_fmt(r) for r in ratio]]) + " |")
    lines.append("")
    if ts.get("roofline"):
        peak = ts.get("matmul_peak_gflops") or {}
        lines += ["### The limit: FLOPs per training step against this CPU's float32 matmul peak", "",
                  "Peak = the best achieved `torch.mm` GFLOP/s over square sizes 64–2048 ("
                  + ", ".join(f"{t}: {v:.0f} GFLOP/s" for t, v in peak.items())
                  + "); FLOPs by `torch.utils.flop_counter.FlopCounterMode` (forward + backward).", "",
                  "| arm | threads | GFLOP / step | step ms | achieved GFLOP/s | fraction of peak |",
                  "|---|---|---|---|---|---|"]
        for r in ts["roofline"]:
            lines.append(f"| {r['arm']} | {r['threads']} | {r['gflop_per_step']:.3f} | {_fmt(r['step_median_ms'])} | "
                         f"{r['achieved_gflops']:.2f} | {_fmt(r['fraction_of_peak'], 2)} |")
        lines.append("")
    rph = ts.get("runs_per_hour")
    if rph:
        one, two = rph["one_run_two_threads"], rph["two_runs_one_thread"]
        lines += [f"**Runs per hour** ({rph['case']} {rph['form']} form, {rph['steps']} training steps per run, data "
                  f"loading included): one run on two threads {one['runs_per_hour']:.1f} runs/h "
                  f"({one['wall_s']:.0f} s), two one-thread runs side by side {two['runs_per_hour']:.1f} runs/h "
                  f"({two['wall_s']:.0f} s for both): **{rph['faster']}** is faster.", ""]
    packed = ts.get("packed_numerics")
    if packed:
        lines += ["**Opt-in, not adopted**: `PnSConfig.packed_encoder_attention` (the paper form's Eq. 5 only where "
                  "it is read; not bit-identical, so the records are not carried over to it; available for the "
                  "next evidence reruns, issue 39):", ""]
        for case, n in packed.items():
            ratio = {t: r.get(f"{case}/paper_packed / {case}/paper") for t, r in ts["ratios"].items()}
            lines.append(f"- {case}: step time packed / default "
                         + ", ".join(f"{_fmt(v)} ({t})" for t, v in ratio.items())
                         + f"; loss max abs diff over {n['steps']} training steps {n['loss_max_abs_diff']:.1e}; "
                         f"test metrics max relative diff {n['test_metric_max_rel_diff']:.1e}")
        lines.append("")
    return lines


def replace_section(readme: str, section: str) -> str:
    """``readme`` with its ``## Performance`` section (up to the next ``## `` heading) replaced."""
    start = readme.find(f"\n{HEADING}\n")
    if start < 0:
        raise ValueError(f"the page has no '{HEADING}' section")
    start += 1
    end = readme.find("\n## ", start + len(HEADING))
    end = len(readme) if end < 0 else end + 1
    return readme[:start] + section.rstrip("\n") + "\n\n" + readme[end:]


def current_section(readme: str) -> str:
    start = readme.find(f"\n{HEADING}\n")
    if start < 0:
        return ""
    start += 1
    end = readme.find("\n## ", start + len(HEADING))
    return readme[start: len(readme) if end < 0 else end + 1].rstrip("\n") + "\n"


def write_readme(summary_path: Path | str = RESULTS_DIR / "summary.json", readme: Path | str = README) -> bool:
    """Regenerate the section of ``readme`` from ``summary_path``; returns whether the file changed."""
    section = performance_section(json.loads(Path(summary_path).read_text()))
    path = Path(readme)
    old = path.read_text()
    new = replace_section(old, section)
    if new != old:
        path.write_text(new)
    return new != old


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--summary", type=Path, default=RESULTS_DIR / "summary.json")
    p.add_argument("--readme", type=Path, default=README)
    p.add_argument("--check", action="store_true", help="only compare; exit 1 on a difference")
    args = p.parse_args(argv)
    section = performance_section(json.loads(args.summary.read_text()))
    if args.check:
        same = current_section(args.readme.read_text()) == section
        print(f"{args.readme} matches summary.json" if same else f"{args.readme}'s Performance section is out of date")
        return 0 if same else 1
    print(f"{args.readme} updated" if write_readme(args.summary, args.readme) else f"{args.readme} already up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
