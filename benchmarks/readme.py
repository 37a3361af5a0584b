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
             "2-core machine are erratic, they are in `benchmarks/results/`). Ratios are medians of per-round "
             "ratios of interleaved runs."
             + (f" `python -m benchmarks.run_all` reproduces them ({wall / 60:.0f} min here)." if wall else ""),
             "", "| benchmark | target | threshold | measured | met |", "|---|---|---|---|---|"]
    targets = [t for t in summary.get("targets", []) if t.get("threads") in HEADLINE]
    for t in targets:
        lines.append(f"| {t.get('benchmark', '')} | {t['target']} | {t['threshold']} | {_value(t)} | "
                     f"{'yes' if t['met'] else '**no**'} |")
    missed = sum(1 for t in targets if not t["met"])
    lines += ["", f"{missed} of {len(targets)} targets missed" + (
        "; `benchmarks/results/summary.md` says why for each, with the profiles in the benchmarks' files."
        if missed else "."), ""]
    return "\n".join(lines)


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
