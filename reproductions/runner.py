"""``pns reproduce TABLE|all|summary|effects|<subcommand> [args]``: the tables, their evidence and its checks.

``TABLE`` (1..10) runs one table's script; ``all`` runs all ten and writes ``summary.md`` / ``summary.json``;
``campaign`` runs Table 1's full-budget plan as concurrent processes (:mod:`pns_reproductions.campaign`);
``demo`` runs the demo's ablation and records its effects (:mod:`pns_reproductions.demo_effects`);
``baselines`` writes ``baselines.json``, the trivial baselines of every split the results evaluate on
(:mod:`pns_reproductions.baselines`); ``effects`` rebuilds ``effects.json``,
``effects.png`` and ``effects_stale.png`` (and, with ``--readme``, the effects block of ``docs/reproducing.md``);
``figure`` draws ``effects.png`` (the current effects) or, with ``--stale``, ``effects_stale.png`` from
``effects.json`` (:mod:`pns_reproductions.figure`); ``render`` re-renders the trivial-baseline block of every
``table*.md`` from its ``table*.json`` and ``baselines.json`` without training
(:func:`pns_reproductions.rendering.render_results`);
``index`` writes ``reproductions/checkpoints/INDEX.json`` (:mod:`pns_reproductions.checkpoints_index`);
``curves`` plots the training curves of a results file's runs (:mod:`pns_reproductions.curves`);
``probes`` runs ``pns probe`` on every dataset the evidence uses (:mod:`pns_reproductions.probes`);
``summary`` only rebuilds the summary from the results files already written;
``seal`` seals run records written before seals existed (:mod:`pns_reproductions.records`);
``fingerprint --against COMMIT`` compares the numbers of every run family at COMMIT and here and records which
families' records carry over (:mod:`pns_reproductions.fingerprint`); ``verify`` reruns records and says whether
their numbers come back (:mod:`pns_reproductions.verify`). ``all`` passes the same
arguments to every script (a flag one script does not know, e.g. Table 1's
``--subsets`` for Table 9, is ignored by that script and listed in its JSON); the tables run in the
order 1, 3 (reuses Table 1), 9, 5, 2, 4, 6, 7, 8, 10, so the shared vehicle runs are trained once.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

__all__ = ["main", "TABLES", "run_all"]

TABLES = tuple(range(1, 11))
ORDER = (1, 3, 9, 5, 2, 4, 6, 7, 8, 10)


def _module(number: int):
    return importlib.import_module(f"pns_reproductions.table{number}")


def _out_dir(rest: list[str]) -> Path:
    from pns_reproductions.common import DEFAULT_RESULTS, DEFAULT_WORK

    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--out", default=None)
    p.add_argument("--smoke", action="store_true")
    known, _ = p.parse_known_args(rest)
    if known.out:
        return Path(known.out)
    return DEFAULT_WORK / "smoke" if known.smoke else DEFAULT_RESULTS


def run_all(rest: list[str], tables=ORDER) -> int:
    """Every table in ``tables`` with the same arguments; a failure is recorded and the others still run."""
    out = _out_dir(rest)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    t_all = time.perf_counter()
    for number in tables:
        t0 = time.perf_counter()
        print(f"\n=== Table {number} ===", flush=True)
        try:
            rc = _module(number).main(list(rest), allow_unknown=True)
            error = None
        except SystemExit as exc:  # argparse errors
            rc, error = int(exc.code or 0) or 2, f"SystemExit({exc.code})"
        except Exception as exc:  # noqa: BLE001 - reported in the summary, the other tables still run
            rc, error = 1, f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        results.append({"table": number, "rc": rc, "error": error, "wall_s": round(time.perf_counter() - t0, 1)})
    summary = write_summary(out, results, rest, time.perf_counter() - t_all)
    print(f"\nsummary: {summary}")
    return 0 if all(r["rc"] == 0 for r in results) else 1


def write_summary(out: Path, results: list[dict], rest: list[str], wall: float) -> Path:
    """``summary.md`` + ``summary.json``: per table its status, wall time, row counts and headline effects."""
    from pns_reproductions.paper_numbers import table
    from pns_reproductions.provenance import git_commit

    entries = []
    for r in sorted(results, key=lambda r: r["table"]):
        entry = dict(r)
        path = out / f"table{r['table']}.json"
        if r["rc"] == 0 and path.is_file():
            data = json.loads(path.read_text())
            statuses = [row["status"] for row in data["rows"]]
            entry.update(
                title=data["title"], measured=sum(s == "measured" or s.startswith("params measured") for s in statuses),
                quoted=sum(s == "quoted" for s in statuses), not_run=sum(s.startswith("not run") for s in statuses),
                effects=data.get("effects", []), dataset=data["setup"].get("dataset"),
                budget=data["setup"].get("budget"), markdown=f"table{r['table']}.md",
                command=data["setup"].get("command"), seeds=data["setup"].get("seeds"),
            )
        else:
            entry["title"] = table(r["table"]).caption
        entries.append(entry)
    commit = git_commit()
    train_s = _unique_run_seconds(out, [e["table"] for e in entries])
    separate = rest == ["(summary of separate runs)"]
    command = "pns reproduce summary" if separate else "pns reproduce all " + " ".join(rest)
    payload = {"command": command, "git_commit": commit, "wall_s": round(wall, 1),
               "distinct_runs_train_eval_s": round(train_s, 1), "tables": entries}
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    lines = ["# Reproduction summary", "", f"- built by: `{command}`" + (
                 " from the per-table results files (each table's own command is in its row below)"
                 if separate else ""),
             f"- git commit: {commit}", f"- wall time of the scripts behind these files: {wall / 60:.1f} min",
             f"- training + evaluation time of the distinct measured runs (each trained once, reused across "
             f"tables): {train_s / 60:.1f} min", "",
             "| table | title | status | measured / quoted / not run rows | dataset | budget | seeds | wall | "
             "command |",
             "|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        status = "ok" if e["rc"] == 0 else f"FAILED ({e['error']})"
        counts = f"{e.get('measured', 0)} / {e.get('quoted', 0)} / {e.get('not_run', 0)}" if "measured" in e else "-"
        link = f"[Table {e['table']}]({e['markdown']})" if e.get("markdown") else f"Table {e['table']}"
        cmd = f"`{e['command']}`" if e.get("command") else "-"
        lines.append(f"| {link} | {e['title']} | {status} | {counts} | {e.get('dataset') or '-'} | "
                     f"{e.get('budget') or '-'} | {e.get('seeds') or '-'} | {e['wall_s']:.0f} s | {cmd} |")
    lines += ["", "## Effects (relative change of the treatment vs its baseline; 95 % CI over seeds)", "",
              "| table | comparison | PnS form | metric | paper | ours (mean) | 95 % CI | verdict |",
              "|---|---|---|---|---|---|---|---|"]
    for e in entries:
        for eff in e.get("effects", []):
            p = "-" if eff["paper_percent"] is None else f"{eff['paper_percent']:+.1f} %"
            o = "-" if eff["ours_percent"] is None else f"{eff['ours_percent']:+.1f} %"
            ci = "-" if eff.get("ci95") is None else f"[{eff['ci95'][0]:+.1f}, {eff['ci95'][1]:+.1f}] %"
            lines.append(f"| {e['table']} | {eff['label']} | {eff.get('pns_form') or '-'} | {eff['metric']} | {p} | "
                         f"{o} | {ci} | {eff.get('verdict') or 'n/a'} |")
    lines.append("")
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    from pns_reproductions.effects import write_effects

    write_effects(out)
    return path


def _unique_run_seconds(out: Path, tables) -> float:
    """Sum of ``run_wall_s`` over the distinct cached runs the results files cite (plus Table 9's timing)."""
    seen: dict[str, float] = {}
    extra = 0.0
    for number in tables:
        path = out / f"table{number}.json"
        if not path.is_file():
            continue
        data = json.loads(path.read_text())
        if number == 9:
            extra += float(data.get("wall_s", 0.0))
            continue
        for row in data.get("rows", []):
            for run in (row.get("protocol_card") or {}).get("runs", []) or []:
                if run.get("run_id") and run.get("run_wall_s") is not None:
                    seen[run["run_id"]] = float(run["run_wall_s"])
    return sum(seen.values()) + extra


def summarize(rest: list[str]) -> int:
    """``pns reproduce summary [--out DIR]``: rebuild ``summary.md`` from the ``table<N>.json`` files already in
    DIR (for results produced by separate per-table commands)."""
    out = _out_dir(rest)
    results = []
    for number in TABLES:
        path = out / f"table{number}.json"
        if path.is_file():
            data = json.loads(path.read_text())
            results.append({"table": number, "rc": 0, "error": None, "wall_s": data.get("wall_s", 0.0),
                            "command": data.get("setup", {}).get("command")})
        else:
            results.append({"table": number, "rc": 1, "error": f"{path.name} missing", "wall_s": 0.0})
    path = write_summary(out, results, ["(summary of separate runs)"], sum(r["wall_s"] for r in results))
    print(f"summary: {path}")
    return 0 if all(r["rc"] == 0 for r in results) else 1


def effects_command(rest: list[str]) -> int:
    """``pns reproduce effects [--out DIR] [--readme FILE] [--check] [--no-figure]``: rebuild ``effects.json``
    from DIR's results files and draw ``effects.png`` (its current effects) and ``effects_stale.png`` (its stale
    ones) from it; ``--readme`` rewrites the effects block of FILE
    (the block lives in ``docs/reproducing.md``); ``--check`` only compares that block."""
    from pns_reproductions.effects import (
        EFFECTS_DOC,
        collect_effects,
        readme_block,
        render_readme_snippet,
        update_readme,
        write_effects,
    )

    p = argparse.ArgumentParser(prog="pns reproduce effects")
    p.add_argument("--out", default=None)
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--readme", default=None,
                   help=f"Markdown file whose effects block is regenerated (the block is in {EFFECTS_DOC})")
    p.add_argument("--check", action="store_true", help="exit 1 when the effects block differs (writes nothing)")
    p.add_argument("--run-store", default=None,
                   help="the run store the evidence files' runs were recorded in (default: <out>/runs): every cited "
                        "run's record is checked (seal, and the per-seed numbers)")
    p.add_argument("--no-figure", dest="figure", action="store_false",
                   help="do not redraw effects.png / effects_stale.png")
    args = p.parse_args(rest)
    out = _out_dir(rest)
    if args.check:
        effects = collect_effects(out, run_store=args.run_store)
        from pns_reproductions.provenance import REPO_ROOT

        doc = Path(args.readme) if args.readme else REPO_ROOT / EFFECTS_DOC
        block = readme_block(doc.read_text())
        same = block == render_readme_snippet(effects)
        print(f"{doc}: effects block is " + ("up to date" if same else
                                           "STALE: run pns reproduce effects --readme " + str(doc)))
        return 0 if same else 1
    path = write_effects(out, run_store=args.run_store)
    print(f"effects: {path}")
    if args.figure:
        from pns_reproductions.figure import figure_path, write_effects_figure

        for stale, kind in ((False, "effects"), (True, "stale effects")):
            rows = write_effects_figure(path, stale=stale)
            print(f"figure: {figure_path(path, stale)} ({len(rows)} {kind})")
    if args.readme:
        import json

        if not update_readme(args.readme, json.loads(path.read_text())):
            print(f"{args.readme} has no effects markers", file=sys.stderr)
            return 1
        print(f"effects block regenerated: {args.readme}")
    return 0


#: ``pns reproduce NAME``: ``module:function`` whose ``function(argv)`` runs it.
_SUBCOMMANDS = {
    "figure": "pns_reproductions.figure:main",
    "render": "pns_reproductions.rendering:render_main",
    "baselines": "pns_reproductions.baselines:main",
    "campaign": "pns_reproductions.campaign:main",
    "demo": "pns_reproductions.demo_effects:main",
    "index": "pns_reproductions.checkpoints_index:main",
    "curves": "pns_reproductions.curves:main",
    "fingerprint": "pns_reproductions.fingerprint:main",
    "seal": "pns_reproductions.records:seal_main",
    "verify": "pns_reproductions.verify:main",
    "probes": "pns_reproductions.probes:main",
    "dose": "pns_reproductions.dose_response:main",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: pns reproduce TABLE|all|baselines|campaign|curves|demo|effects|figure|fingerprint|index|probes|"
              "render|seal|summary|verify [args]   "
              "(TABLE = 1..10; `pns reproduce 2 --help` lists a table's flags; `summary --out DIR` rebuilds "
              "summary.md from DIR's table<N>.json)")
        return 0 if argv else 2
    which, rest = argv[0], argv[1:]
    if which == "all" and ("-h" in rest or "--help" in rest):
        print("usage: pns reproduce all [flags]: runs tables 1-10 with the same flags (each table ignores the "
              "flags it does not know) and writes summary.md; `pns reproduce N --help` lists table N's flags")
        return 0
    if which == "all":
        return run_all(rest)
    if which == "summary":
        return summarize(rest)
    if which == "effects":
        return effects_command(rest)
    if which in _SUBCOMMANDS:  # imported only when asked for
        module, _, function = _SUBCOMMANDS[which].partition(":")
        return int(getattr(importlib.import_module(module), function)(rest) or 0)
    try:
        number = int(which.removeprefix("table"))
    except ValueError:
        number = -1
    if number not in TABLES:
        names = ", ".join(sorted([*_SUBCOMMANDS, "effects"]))
        print(f"pns reproduce: unknown table {which!r}; use 1..10, all, {names} or summary", file=sys.stderr)
        return 2
    return int(_module(number).main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
