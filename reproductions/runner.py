"""``pns reproduce TABLE|all|<command> [args]``: the paper's tables, their evidence and its checks.

``TABLE`` (1..10) runs one table's spec (:mod:`pns_reproductions.tables`); ``all`` runs the ten in the order 1, 3, 9,
5, 2, 4, 6, 7, 8, 10 (so the shared vehicle runs are trained once) with the same arguments (a flag one table does
not know is ignored and listed in its JSON) and writes ``summary.md`` / ``summary.json``; ``summary`` rebuilds the
summary from the results files already written. The other commands: ``effects`` (``effects.json``, its figures and,
with ``--readme``, the effects block of ``docs/reproducing.md``), ``figure``, ``render`` (the trivial-baseline
block of every ``table*.md``), ``baselines`` (``baselines.json``), ``curves``, ``campaign``, ``demo``, ``index``,
``probes``, ``seal``, ``fingerprint``, ``verify``, ``portable`` (the path migration), ``dose`` and ``budget`` (the
learning curves that find Table 1's competence budget).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

from pns_reproductions.tables import DEFAULT_RESULTS, DEFAULT_WORK, effects_config, experiment, portable_argv

__all__ = ["main", "TABLES", "run_all", "write_summary", "EFFECTS_DOC", "EFFECTS_SOURCE"]

TABLES = tuple(range(1, 11))
ORDER = (1, 3, 9, 5, 2, 4, 6, 7, 8, 10)
#: The Markdown page that holds the effects block, and how the block names its source.
EFFECTS_DOC = "docs/reproducing.md"
EFFECTS_SOURCE = "reproductions/results/effects.json"


def _out_dir(rest: list[str]) -> Path:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--out", default=None)
    p.add_argument("--smoke", action="store_true")
    known, _ = p.parse_known_args(rest)
    return Path(known.out) if known.out else DEFAULT_WORK / "smoke" if known.smoke else DEFAULT_RESULTS


def run_all(rest: list[str], tables=ORDER) -> int:
    """Every table in ``tables`` with the same arguments and one run store; a failure is recorded and the others
    still run."""
    from pns_reproductions import tables as t

    out = _out_dir(rest)
    out.mkdir(parents=True, exist_ok=True)
    results, t_all, store = [], time.perf_counter(), None
    for number in tables:
        t0 = time.perf_counter()
        print(f"\n=== Table {number} ===", flush=True)
        try:
            if store is None and "train" in experiment(number).texts.get("cli", {}).get("families", ["train"]):
                args = t._parse(number, list(rest), allow_unknown=True)
                store = t.run_store(args, Path(args.out))
            rc, error = t.run_table(number, list(rest), allow_unknown=True, store=store), None
        except SystemExit as exc:  # argparse errors, a dirty tree
            rc, error = int(exc.code or 0) or 2, f"SystemExit({exc.code})"
        except Exception as exc:  # noqa: BLE001 - reported in the summary, the other tables still run
            rc, error = 1, f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        results.append({"table": number, "rc": rc, "error": error, "wall_s": round(time.perf_counter() - t0, 1)})
    print(f"\nsummary: {write_summary(out, results, rest, time.perf_counter() - t_all)}")
    return 0 if all(r["rc"] == 0 for r in results) else 1


def write_summary(out: Path, results: list[dict], rest: list[str], wall: float) -> Path:
    """``summary.md`` + ``summary.json``: per table its status, wall time, row counts and headline effects."""
    from pns_plugin.experiments.provenance import git_commit
    from pns_plugin.experiments.report import write_effects
    from pns_plugin.experiments.runner import Status

    entries = []
    for r in sorted(results, key=lambda r: r["table"]):
        entry, path = dict(r), out / f"table{r['table']}.json"
        if r["rc"] == 0 and path.is_file():
            data = json.loads(path.read_text())
            statuses = [Status.parse(row["status"]) for row in data["rows"]]
            entry.update(title=data["title"], measured=sum(s in (Status.MEASURED, Status.PARTIAL) for s in statuses),
                         quoted=statuses.count(Status.QUOTED), not_run=statuses.count(Status.NOT_RUN),
                         effects=data.get("effects", []), dataset=data["setup"].get("dataset"),
                         budget=data["setup"].get("budget"), markdown=f"table{r['table']}.md",
                         command=data["setup"].get("command"), seeds=data["setup"].get("seeds"))
        else:
            entry["title"] = experiment(r["table"]).extra["paper"]["caption"]
        entries.append(entry)
    seen: dict[str, float] = {}
    extra = 0.0
    for e in entries:
        path = out / f"table{e['table']}.json"
        if not path.is_file():
            continue
        data = json.loads(path.read_text())
        extra += float(data.get("wall_s", 0.0)) if e["table"] == 9 else 0.0
        for row in data.get("rows", []) if e["table"] != 9 else []:
            for run in (row.get("protocol_card") or {}).get("runs", []) or []:
                if run.get("run_id") and run.get("run_wall_s") is not None:
                    seen[run["run_id"]] = float(run["run_wall_s"])
    train_s = sum(seen.values()) + extra
    separate = rest == ["(summary of separate runs)"]
    command = "pns reproduce summary" if separate else "pns reproduce all " + " ".join(portable_argv(rest))
    commit = git_commit()
    payload = {"command": command, "git_commit": commit, "wall_s": round(wall, 1),
               "distinct_runs_train_eval_s": round(train_s, 1), "tables": entries}
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=str) + "\n")
    lines = ["# Reproduction summary", "", f"- built by: `{command}`" + (
        " from the per-table results files (each table's own command is in its row below)" if separate else ""),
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
        lines.append(f"| {link} | {e['title']} | {status} | {counts} | {e.get('dataset') or '-'} | "
                     f"{e.get('budget') or '-'} | {e.get('seeds') or '-'} | {e['wall_s']:.0f} s | "
                     + (f"`{e['command']}`" if e.get("command") else "-") + " |")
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
    (out / "summary.md").write_text("\n".join(lines + [""]))
    write_effects(out, config=effects_config())
    return out / "summary.md"


def summarize(rest: list[str]) -> int:
    """``pns reproduce summary [--out DIR]``: the summary of the ``table<N>.json`` files already in DIR."""
    out, results = _out_dir(rest), []
    for number in TABLES:
        path = out / f"table{number}.json"
        if path.is_file():
            data = json.loads(path.read_text())
            results.append({"table": number, "rc": 0, "error": None, "wall_s": data.get("wall_s", 0.0),
                            "command": data.get("setup", {}).get("command")})
        else:
            results.append({"table": number, "rc": 1, "error": f"{path.name} missing", "wall_s": 0.0})
    print(f"summary: {write_summary(out, results, ['(summary of separate runs)'], sum(r['wall_s'] for r in results))}")
    return 0 if all(r["rc"] == 0 for r in results) else 1


def effects_command(rest: list[str]) -> int:
    """``pns reproduce effects [--out DIR] [--readme FILE] [--check] [--no-figure]``: ``effects.json`` from DIR's
    results files, ``effects.png`` / ``effects_stale.png`` from it; ``--readme`` rewrites FILE's effects block,
    ``--check`` only compares that block (exit 1 when it differs)."""
    from pns_plugin.experiments.figure import figure_path, write_effects_figure
    from pns_plugin.experiments.provenance import REPO_ROOT
    from pns_plugin.experiments.report import carry_build_stamps as restamp
    from pns_plugin.experiments.report import collect_effects, readme_block, render_readme_snippet, update_readme
    from pns_plugin.experiments.report import write_effects as write

    p = argparse.ArgumentParser(prog="pns reproduce effects")
    p.add_argument("--out", default=None)
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--readme", default=None, help=f"Markdown file whose effects block is regenerated ({EFFECTS_DOC})")
    p.add_argument("--check", action="store_true", help="exit 1 when the effects block differs (writes nothing)")
    p.add_argument("--run-store", default=None, help="the run store the evidence files' runs were recorded in "
                   "(default: <out>/runs): every cited run's record is checked (seal, and the per-seed numbers)")
    p.add_argument("--no-figure", dest="figure", action="store_false", help="do not redraw the figures")
    args = p.parse_args(rest)
    out = _out_dir(rest)
    config = effects_config(store=args.run_store)
    if args.check:
        doc = Path(args.readme) if args.readme else REPO_ROOT / EFFECTS_DOC
        fresh = restamp(collect_effects(out, config=config), out / "effects.json")
        same = readme_block(doc.read_text(), EFFECTS_SOURCE) == render_readme_snippet(fresh, EFFECTS_SOURCE)
        print(f"{doc}: effects block is " + ("up to date" if same else "STALE: run pns reproduce effects --readme "
                                           + str(doc)))
        return 0 if same else 1
    path = write(out, config=config)
    print(f"effects: {path}")
    if args.figure:
        for stale, kind in ((False, "effects"), (True, "stale effects")):
            print(f"figure: {figure_path(path, stale)} ({len(write_effects_figure(path, stale=stale))} {kind})")
    if args.readme:
        if not update_readme(args.readme, json.loads(path.read_text()), EFFECTS_SOURCE):
            print(f"{args.readme} has no effects markers", file=sys.stderr)
            return 1
        print(f"effects block regenerated: {args.readme}")
    return 0


def figure_command(argv: list[str]) -> int:
    """``pns reproduce figure [--effects FILE] [--png OUT] [--stale]``: ``effects.png`` (or ``effects_stale.png``)."""
    from pns_plugin.experiments.figure import STALE_PNG, figure_path, write_effects_figure

    p = argparse.ArgumentParser(prog="pns reproduce figure", description="the effects figure of an effects.json")
    p.add_argument("--effects", type=Path, default=DEFAULT_RESULTS / "effects.json", help="effects.json to draw")
    p.add_argument("--png", type=Path, default=None,
                   help=f"output PNG (default: effects.png, with --stale {STALE_PNG}, beside --effects)")
    p.add_argument("--stale", action="store_true", help="draw the stale effects (results of earlier code) instead")
    args = p.parse_args(argv)
    rows = write_effects_figure(args.effects, args.png, stale=args.stale)
    print(f"figure: {args.png or figure_path(args.effects, args.stale)} ({len(rows)} "
          f"{'stale effects' if args.stale else 'effects'})")
    return 0


def render_command(argv: list[str]) -> int:
    """``pns reproduce render [--out DIR]``: refresh the trivial-baseline block of DIR's ``table*.md``."""
    from pns_reproductions.tables import paper

    from pns_plugin.experiments.report import render_results

    p = argparse.ArgumentParser(prog="pns reproduce render", description="re-render the trivial-baseline rows of "
                                "every table*.md from its table*.json and baselines.json, without training")
    p.add_argument("--out", default=None, help="results folder (default: reproductions/results)")
    folder = Path(p.parse_args(argv).out or DEFAULT_RESULTS)
    changed = render_results(folder, lambda n: dict(paper(int(n)).columns) if n in TABLES else {}, "table*.json")
    print(f"rendered: {len(changed)} file(s) changed in {folder}" + "".join(f"\n  {c}" for c in changed))
    return 0


def baselines_command(argv: list[str]) -> int:
    """``pns reproduce baselines [--out DIR] [--allow-dirty]``: ``DIR/baselines.json`` from the data at
    ``PNS_DATA_ROOT``, then the trivial-baseline block of every ``table*.md``."""
    from pns_reproductions.demo_effects import baseline_data

    from pns_plugin.experiments.baselines import write_baselines
    from pns_plugin.experiments.provenance import tree_state

    p = argparse.ArgumentParser(prog="pns reproduce baselines", description=baselines_command.__doc__)
    p.add_argument("--out", default=None, help="results folder to read and write (default: reproductions/results)")
    p.add_argument("--allow-dirty", action="store_true", help="write from a dirty tree (stamped in the file)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else DEFAULT_RESULTS
    if tree_state().dirty and not args.allow_dirty:
        print("pns reproduce baselines: the tree is dirty (commit first, or --allow-dirty)", file=sys.stderr)
        return 2
    path = write_baselines(out, effects_config().files(out), baseline_data, args.progress)
    payload = json.loads(path.read_text())
    print(f"baselines: {path} ({len(payload['evaluations'])} evaluations, {len(payload['effects'])} effects)")
    return render_command(["--out", str(out)])


def curves_command(argv: list[str]) -> int:
    """``pns reproduce curves RESULTS.json [--work-dir D] [--run-store D] [--out PNG] [--keys ...]``."""
    from pns_plugin.experiments.curves import DEFAULT_KEYS, write_curves

    p = argparse.ArgumentParser(prog="pns reproduce curves", description="training curves of a results file's runs")
    p.add_argument("results", help="a table<N>.json written by pns reproduce")
    p.add_argument("--work-dir", default="runs/reproductions", help="where its runs are cached (default %(default)s)")
    p.add_argument("--run-store", default=None, help="folder of run records (default <results folder>/runs)")
    p.add_argument("--out", default=None, help="PNG to write (default <results stem>_curves.png beside it)")
    p.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS), help="history keys, one panel each")
    args = p.parse_args(argv)
    try:
        png, js = write_curves(args.results, args.work_dir, args.out, tuple(args.keys), args.run_store)
    except (OSError, ValueError, KeyError) as exc:
        print(f"pns reproduce curves: {exc}", file=sys.stderr)
        return 1
    print(f"curves: {png}  {js}")
    return 0


def seal_command(argv: list[str]) -> int:
    """``pns reproduce seal [--store DIR] [--check]``: seal the store's unsealed records (sealed ones are checked,
    never resealed); ``--check`` only checks and exits 1 on any unsealed record."""
    from pns_plugin.experiments.records import seal_store

    p = argparse.ArgumentParser(prog="pns reproduce seal", description=seal_command.__doc__)
    p.add_argument("--store", default=None, help="run store (default: reproductions/results/runs)")
    p.add_argument("--check", action="store_true", help="check every seal, write nothing")
    args = p.parse_args(argv)
    store = Path(args.store) if args.store else DEFAULT_RESULTS / "runs"
    checked, sealed, unsealed = seal_store(store, args.check)
    for path in unsealed:
        print(f"unsealed: {path}")
    print(f"{store}: {checked} record(s) match their seal, {sealed} sealed now"
          + (f", {len(unsealed)} unsealed" if args.check else ""))
    return 1 if unsealed else 0


#: ``pns reproduce NAME`` -> ``module:function`` whose ``function(argv)`` runs it.
_SUBCOMMANDS = {
    "figure": "pns_reproductions.runner:figure_command", "render": "pns_reproductions.runner:render_command",
    "baselines": "pns_reproductions.runner:baselines_command", "curves": "pns_reproductions.runner:curves_command",
    "seal": "pns_reproductions.runner:seal_command", "effects": "pns_reproductions.runner:effects_command",
    "summary": "pns_reproductions.runner:summarize", "campaign": "pns_reproductions.campaign:main",
    "demo": "pns_reproductions.demo_effects:main", "index": "pns_reproductions.checkpoints_index:main",
    "fingerprint": "pns_reproductions.fingerprint:main", "verify": "pns_reproductions.verify:main",
    "probes": "pns_reproductions.probes:main", "portable": "pns_reproductions.portable:main",
    "dose": "pns_reproductions.dose_response:main", "budget": "pns_reproductions.budget:main",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: pns reproduce TABLE|all|" + "|".join(sorted(_SUBCOMMANDS)) + " [args]   (TABLE = 1..10; "
              "`pns reproduce 2 --help` lists a table's flags; `summary --out DIR` rebuilds summary.md from DIR's "
              "table<N>.json)")
        return 0 if argv else 2
    which, rest = argv[0], argv[1:]
    if which == "all" and ("-h" in rest or "--help" in rest):
        print("usage: pns reproduce all [flags]: runs tables 1-10 with the same flags (each table ignores the flags "
              "it does not know) and writes summary.md; `pns reproduce N --help` lists table N's flags")
        return 0
    if which == "all":
        return run_all(rest)
    if which in _SUBCOMMANDS:  # imported only when asked for
        module, _, function = _SUBCOMMANDS[which].partition(":")
        return int(getattr(importlib.import_module(module), function)(rest) or 0)
    try:
        number = int(which.removeprefix("table"))
    except ValueError:
        number = -1
    if number not in TABLES:
        print(f"pns reproduce: unknown table {which!r}; use 1..10, all, {', '.join(sorted(_SUBCOMMANDS))}",
              file=sys.stderr)
        return 2
    from pns_reproductions.tables import table_main

    return int(table_main(number)(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
