"""``pns reproduce N``: one paper table = its spec (``specs/tableN.toml``) on the library's runner and report writer.

The tables keep the command lines they always had (``--recipe``, ``--subsets``, ``--map-seeds`` ...: the flag
families below, each table's listed in its spec's ``texts.cli``); :func:`params_of` turns them into the runner's
:class:`~pns_plugin.experiments.runner.Params`. Every run goes through the content-addressed run store
(:class:`~pns_plugin.experiments.store.RunStore`) whose committed records (``results/runs``) carry over between
code versions by the fingerprint ledger (:mod:`pns_reproductions.fingerprint`).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError
from pns_plugin.experiments import spec as specs
from pns_plugin.experiments.provenance import REPO_ROOT, tree_state
from pns_plugin.experiments.report import EffectsConfig, Group, Report, setup_block
from pns_plugin.experiments.runner import PaperTable, Params, Runner
from pns_plugin.experiments.store import RunStore

__all__ = ["SPECS", "DEFAULT_RESULTS", "DEFAULT_WORK", "COMMAND_DIR", "experiment", "paper", "parser", "params_of",
           "run_store", "run_table", "table_main", "effects_config", "check_tree", "DirtyTreeError", "portable_argv"]

SPECS = Path(__file__).resolve().parent / "specs"
DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_WORK = REPO_ROOT / "runs" / "reproductions"
#: How run records and results name the work folder (``pns reproduce``'s default, from the repository).
COMMAND_DIR = "runs/reproductions/runs"
ETH_UCY_SUBSETS = ("eth", "hotel", "univ", "zara1", "zara2")


class DirtyTreeError(SystemExit):
    """Raised (exit status 2) when results would be written from a dirty tree without ``--allow-dirty``."""


@functools.cache
def experiment(number: int) -> specs.Experiment:
    """Table ``number``'s spec."""
    return specs.load(SPECS / f"table{number}.toml")


@functools.cache
def paper(number: int) -> PaperTable:
    """The paper's Table ``number`` (its spec's ``[paper]``; nan cells are ``None``)."""
    raw = experiment(number).extra["paper"]
    rows = {r: {m: (None if v != v else v) for m, v in cells.items()} for r, cells in raw.get("rows", {}).items()}
    return PaperTable.from_dict(number, {**raw, "rows": rows})


def effects_config(results: str | Path | None = None, store: str | Path | None = None) -> EffectsConfig:
    """How ``effects.json`` is made from the results folder: the table files, then the demo's; their cited runs'
    records in ``store`` (default ``<results>/runs``)."""
    import re

    def files(folder: Path) -> list[Path]:
        tables = sorted((p for p in folder.glob("table*.json") if not p.name.endswith("_curves.json")),
                        key=lambda p: (len(p.name), p.name))
        demos = [p for p in (folder / "demo.json",) if p.is_file()]
        demos += sorted(p for p in folder.glob("demo_*.json") if re.fullmatch(r"demo_[0-9a-f]{7,40}\.json", p.name))
        return tables + demos

    def legacy(entry: dict[str, Any]) -> str | None:  # demo entries written before entries stated their hypothesis
        if entry.get("table") == "demo":
            return "increase" if "λ = 0" in entry["comparison"] else "decrease"
        return None

    common = specs._toml(SPECS / "common.toml")["experiment"]
    return EffectsConfig(files=files, check_only=dict(common["check_only"]), legacy_expected=legacy,
                         store=None if store is None else str(store))


# ------------------------------------------------------------------------------------------------ the command line
def _metres(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a distance in metres >= 0, got {text!r}")
    return value


def _key_value(keys):
    def parse(text: str) -> tuple[str, int]:
        key, sep, value = text.partition("=")
        if not sep or key not in keys or not value.isdigit() or int(value) < 1:
            raise argparse.ArgumentTypeError(
                f"expected KEY=EPOCHS with KEY one of {', '.join(keys)} and EPOCHS >= 1, got {text!r}")
        return key, int(value)
    return parse


def parser(number: int | str) -> argparse.ArgumentParser:
    """Table ``number``'s command line (its spec's ``texts.cli``: ``families``, ``datasets``, ``dataset``)."""
    e = experiment(number)
    cli = e.texts.get("cli", {})
    families = cli.get("families", ["train"])
    p = argparse.ArgumentParser(prog=f"python -m pns_reproductions.table{number}", description=e.description)
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    if cli.get("datasets"):
        p.add_argument("--dataset", default=cli.get("dataset", cli["datasets"][0]), choices=list(cli["datasets"]))
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="seeds; mean ± std over them when > 1, a 95 %% CI and a verdict per effect from 3 on")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:1 ...")
    p.add_argument("--out", default=None, help=f"results folder (default: {DEFAULT_RESULTS.relative_to(REPO_ROOT)}, "
                                               "or runs/reproductions/smoke with --smoke)")
    p.add_argument("--name", default=None, help=f"results file stem (default: table{number})")
    p.add_argument("--smoke", action="store_true", help="every code path in seconds on tiny data (CI)")
    p.add_argument("--allow-dirty", action="store_true",
                   help="write results even though the working tree has uncommitted changes (stamped in the files)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a shared 2-core machine more threads oversubscribe the "
                        "cores and run many times slower; 0 leaves torch's default)")
    if "train" in families:
        p.add_argument("--pns-forms", nargs="+", default=["paper", "extended"], choices=["paper", "extended"],
                       help="PnS forms to run: paper (PnSConfig.paper(), the paper's rows) and/or extended "
                            "(PnSConfig() defaults, extra rows); default both")
        p.add_argument("--paper-budget", action="store_true",
                       help="the paper's full settings (GATraj 1000 epochs / LAformer 50 epochs, whole splits)")
        p.add_argument("--recipe", action="store_true",
                       help="the competence recipe: the budget at which the model without PnS beat the trivial "
                            "baselines here, validation every epoch, the test split read once with the "
                            "validation-selected model")
        p.add_argument("--epochs", type=int, default=None, help="override the budget's epochs")
        p.add_argument("--max-steps-per-epoch", type=int, default=None, help="override: batches per epoch (0 = all)")
        p.add_argument("--batch-size", type=int, default=None, help="override: scenes / samples per batch")
        p.add_argument("--limit", type=int, default=None, help="override: vehicle sequences per split (0 = all)")
        p.add_argument("--work-dir", default=None, help="cached runs (default: runs/reproductions/runs)")
        p.add_argument("--run-store", default=None,
                       help="folder of finished runs' records reused on any machine at the same numerics version "
                            "(default: <out>/runs, committed with the results; 'none' disables it; never with --smoke)")
        p.add_argument("--no-reuse", dest="reuse", action="store_false",
                       help="retrain even when an identical configuration was already trained")
        p.add_argument("--reuse-only", action="store_true",
                       help="train nothing: rebuild the table from finished runs; a seed without one is left out and "
                            "named, a row without any reads 'not run'")
        p.add_argument("--progress", action="store_true", help="tqdm progress bars")
        p.add_argument("--jobs", type=int, default=None,
                       help="training processes of --threads threads each (default: one per usable core on a CPU, "
                            "one after the other on a GPU or with --smoke; 0: one after the other, in this process)")
    if "vehicle" in families:
        p.add_argument("--mode-models", choices=["shared", "separate"], default=None,
                       help="one 10-mode model for K=5 and K=10 (shared, default) or separate 5- and 10-mode models "
                            "(default with --paper-budget)")
        p.add_argument("--targets", choices=["focal", "all"], default="focal",
                       help="Argoverse 1: focal (the AGENT) or all (every vehicle observed at all 50 steps is a "
                            "training target); evaluation stays on the AGENT")
        p.add_argument("--min-target-displacement", type=_metres, default=None, metavar="METRES",
                       help="train only on targets that move at least METRES over the future; val/test keep every "
                            "target (default: all targets)")
        p.add_argument("--nuscenes-version", default="v1.0-trainval")
    if "eth" in families:
        p.add_argument("--subsets", nargs="+", default=None, choices=[*ETH_UCY_SUBSETS, "all"],
                       help="held-out subsets (default zara2 hotel; all five with --paper-budget)")
        p.add_argument("--protocol", default="gatraj", choices=["gatraj", "sgan"], help="ETH/UCY protocol")
        p.add_argument("--with-fixed", action="store_true",
                       help="also run our fixed-attention GATraj (an extra row; the paper's rows use the published "
                            "one)")
        p.add_argument("--baseline-only", action="store_true",
                       help="train only the published GATraj (no PnS row): its competence against the trivial "
                            "baselines, checked before the PnS runs are spent; the PnS rows read 'not run'")
        p.add_argument("--world-standin", action="store_true",
                       help="with --smoke only: a tiny generated world in place of each ETH/UCY split (never evidence)")
    if "maps" in families:
        keys = [b.name for b in e.blocks]
        p.add_argument("--datasets", nargs="+", default=None, choices=keys, metavar="KEY",
                       help="several datasets in one results file (replaces --dataset); choices: " + ", ".join(keys))
        p.add_argument("--map-seeds", type=int, nargs="+", default=None, metavar="SEED",
                       help="seeds of the map rows (default: --seeds); every effect and share pairs the seeds its "
                            "rows share")
        p.add_argument("--map-forms", nargs="+", default=None, choices=["paper", "extended"], metavar="FORM",
                       help="PnS forms of the map rows (default: --pns-forms)")
        p.add_argument("--skip-map-rows", action="store_true", help="run only the map-free rows")
        p.add_argument("--dataset-epochs", nargs="+", default=None, type=_key_value(keys), metavar="KEY=EPOCHS",
                       help="per-dataset epochs, e.g. av2_sensor=3 argoverse2=25 (over --epochs and the defaults)")
    if "timing" in families:
        p.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                       help="samples per batch (default: the paper's 12 32; 12 with --smoke)")
        p.add_argument("--repeats", type=int, default=None, help="timed forwards per model and batch (default 20)")
        p.add_argument("--warmup", type=int, default=None, help="untimed forwards first (default 3)")
        p.add_argument("--no-refinement-rows", dest="refinement_rows", action="store_false",
                       help="skip the rows with LAformer's stage-two refinement")
    return p


def check_tree(args: argparse.Namespace):
    """The tree state at the start; a dirty tree is refused (:class:`DirtyTreeError`, before anything trains) unless
    ``--allow-dirty`` or ``--smoke`` (smoke output is never evidence; it is stamped all the same)."""
    state = tree_state()
    if state.dirty and not (getattr(args, "allow_dirty", False) or getattr(args, "smoke", False)):
        shown = ", ".join(state.changed[:8]) + (" ..." if len(state.changed) > 8 else "")
        print(f"pns reproduce: refusing to write results from a dirty working tree at {state.commit[:12]} "
              f"({len(state.changed)} changed or untracked file(s): {shown}). Commit first, or pass "
              f"--allow-dirty (stamped in every results file).", file=sys.stderr)
        raise DirtyTreeError(2)
    return state


def _blocks(number: int, args: argparse.Namespace) -> tuple[str, ...] | None:
    e = experiment(number)
    cli = e.texts.get("cli", {})
    if getattr(args, "subsets", None) is not None or "eth" in cli.get("families", []):
        if args.subsets:
            return ETH_UCY_SUBSETS if "all" in args.subsets else tuple(s for s in ETH_UCY_SUBSETS if s in args.subsets)
        if args.smoke:
            return ("hotel",)
        return ETH_UCY_SUBSETS if getattr(args, "paper_budget", False) else ("zara2", "hotel")
    if getattr(args, "datasets", None):
        return tuple(dict.fromkeys(args.datasets))
    if hasattr(args, "dataset"):
        return tuple(cli.get("dataset_blocks", {}).get(args.dataset, [args.dataset]))
    return None


def params_of(number: int, args: argparse.Namespace) -> Params:
    """The runner's parameters of a table's parsed command line."""
    e = experiment(number)
    families = e.texts.get("cli", {}).get("families", ["train"])
    recipe = ("smoke" if args.smoke else "paper" if getattr(args, "paper_budget", False) else
              "recipe" if getattr(args, "recipe", False) else "default")
    overrides = {k: getattr(args, k, None) for k in ("epochs", "max_steps_per_epoch", "batch_size")}
    if "vehicle" in families:
        overrides["limit"] = getattr(args, "limit", None)
    import torch

    threads = args.threads or torch.get_num_threads()
    forms = tuple(getattr(args, "pns_forms", ("paper", "extended")))
    params = Params(seeds=tuple(args.seeds), recipe=recipe, overrides=overrides,
                    forms=forms if e.texts.get("cli", {}).get("forms", True) else None, blocks=_blocks(number, args),
                    reuse_only=getattr(args, "reuse_only", False), device=args.device, threads=threads,
                    progress=getattr(args, "progress", False), data_root=_data_root(args),
                    jobs=_jobs(args))
    if "vehicle" in families:
        if args.min_target_displacement is not None:
            params.options["min_target_displacement"] = args.min_target_displacement
        params.block_options["argoverse1"] = {"targets": args.targets}
        if args.nuscenes_version != "v1.0-trainval":
            params.block_options["nuscenes"] = {"nuscenes_version": args.nuscenes_version}
        if (args.mode_models or ("separate" if getattr(args, "paper_budget", False) else "shared")) == "separate":
            params.modes = ("separate",)
    if "eth" in families:
        params.options["protocol"] = args.protocol
        if args.world_standin and args.smoke:  # a different tiny world per split, 12-20 training scenes
            params.block_options = {s: {"dataset": "world", "world_scenes": 12 + 2 * i, "eval_scenes": 4,
                                        "subset": "zara2", "protocol": "gatraj", "min_agents": 1}
                                    for i, s in enumerate(ETH_UCY_SUBSETS)}
        if args.with_fixed:
            params.include = tuple(a.name for a in e.arms if a.optional)
        if args.baseline_only:
            params.only = tuple(a.name for a in e.arms if a.pns is None and a.improvement is None)
    if "maps" in families:
        if args.map_seeds:
            params.tag_seeds["map"] = tuple(args.map_seeds)
        if args.map_forms:
            params.tag_forms["map"] = tuple(args.map_forms)
            params.form_flags["map"] = "--map-forms"
        if args.skip_map_rows:
            params.skip_tags["map"] = "not run: --skip-map-rows (map-free rows only in this run)"
        params.block_epochs = dict(args.dataset_epochs or ())
    return params


def _jobs(args: argparse.Namespace) -> int:
    """``--jobs``, or when unset :func:`~pns_plugin.experiments.store.auto_workers`' default for the device."""
    from pns_plugin.experiments.store import auto_workers

    jobs = getattr(args, "jobs", None)
    return auto_workers(args.device, smoke=args.smoke) if jobs is None else jobs


def _data_root(args: argparse.Namespace) -> str | None:
    value = getattr(args, "data_root", None) or os.environ.get("PNS_DATA_ROOT") or ""
    return str(Path(value).expanduser()) if value and Path(value).expanduser().is_dir() else None


def run_store(args: argparse.Namespace, out: Path) -> RunStore:
    """The run store of a table's command line (``--work-dir``, ``--run-store``, ``--no-reuse``)."""
    work = Path(args.work_dir) if getattr(args, "work_dir", None) else DEFAULT_WORK / (
        "smoke-runs" if args.smoke else "runs")
    store = getattr(args, "run_store", None)
    store = None if args.smoke or store == "none" else Path(store) if store else out / "runs"
    from pns_reproductions.fingerprint import ledger

    book = ledger()
    return RunStore(work, store, command_dir=COMMAND_DIR, numerics=book.numerics, carry_over=book.carry_over,
                    reuse=getattr(args, "reuse", True))


def portable_argv(argv: list[str]) -> list[str]:
    """``argv`` without the flags that only say where this machine keeps things (``--out``, ``--work-dir``,
    ``--run-store``, ``--data-root``, ``--work``, ``--store``, ``--demo-out``) and with only the file name of an input
    (``--from``): a results file's command runs anywhere."""
    where = ("--out", "--work-dir", "--run-store", "--data-root", "--work", "--store", "--demo-out")
    out, skip, name = [], False, False
    for arg in argv:
        if skip:
            skip = False
        elif name:
            out.append(Path(arg).name)
            name = False
        elif arg in where:
            skip = True
        elif arg == "--from":
            out.append(arg)
            name = True
        elif arg.startswith("--from="):
            out.append("--from=" + Path(arg.split("=", 1)[1]).name)
        elif not arg.startswith(tuple(w + "=" for w in where)):
            out.append(arg)
    return out


def command_line(number: int | str, argv: list[str]) -> str:
    """The command that produced a results file (portable: :func:`portable_argv`)."""
    argv = portable_argv(argv)
    tail = (" " + " ".join(argv)) if argv else ""
    return f"pns reproduce {number}{tail}  (= python -m pns_reproductions.table{number}{tail})"


def _parse(number: int, argv: list[str] | None, allow_unknown: bool) -> argparse.Namespace:
    p = parser(number)
    if allow_unknown:
        args, unknown = p.parse_known_args(argv)
    else:
        args, unknown = p.parse_args(argv), []
    args.ignored_args, args.argv = unknown, list(sys.argv[1:] if argv is None else argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    args.out = args.out or str(DEFAULT_WORK / "smoke" if args.smoke else DEFAULT_RESULTS)
    args.tree = check_tree(args)
    return args


def run_table(number: int, argv: list[str] | None = None, allow_unknown: bool = False,
              store: RunStore | None = None) -> int:
    """Run table ``number`` (its command line ``argv``); writes ``<out>/<name>.md`` / ``.json`` and ``effects.json``."""
    args = _parse(number, argv, allow_unknown)
    t0 = time.perf_counter()
    e = experiment(number)
    params = params_of(number, args)
    runner = Runner(e, params, store or run_store(args, Path(args.out)), paper(number))
    runner.args = args  # the hooks read the table's own flags (Table 9's timing, Table 3's reuse of Table 1)
    report = build_report(runner, command_line(number, args.argv), args.tree, args)
    report.name = args.name
    report.wall_s = time.perf_counter() - t0
    config = effects_config(store=runner.store.store)  # the table's own --run-store checks its runs
    config.work_dir = str(runner.store.work_dir)
    md, js = report.write(args.out, config)
    print(md.read_text())
    print(f"saved: {md}  {js}  {Path(args.out) / 'effects.json'}", flush=True)
    return 0


def build_report(runner: Runner, command: str, state, args: argparse.Namespace) -> Report:
    """The report of a runner's rows: setup, effects, groups, notes and the hooks' sections."""
    e, hooks = runner.experiment, runner.hooks
    rows = runner.run()
    budget = runner.budgets.get(runner.selected_blocks()[0].name) if runner.selected_blocks() else None
    recipe = e.recipes.get(runner.params.recipe) if runner.params.recipe == "recipe" else None
    setup = setup_block(runner.params.seeds, runner.params.device, state, command, allow_dirty=args.allow_dirty,
                        smoke=args.smoke, ignored_args=args.ignored_args,
                        budget=budget if hooks.one_budget() else None, recipe=recipe, extra=hooks.setup())
    groups = [Group(**g) for g in hooks.groups(rows)]
    prefixed = any(b.metric_prefix for b in e.blocks)
    metrics = list(dict.fromkeys(m for b in e.blocks for m in runner.metrics_of(b))) if prefixed else list(
        e.metrics or runner.paper.columns)
    report = Report(e.table, e.title, metrics, rows, setup, runner.paper,
                    hooks.notes(), runner.effects(), groups=groups, paper_rows=list(e.texts.get("paper_rows", [])),
                    paper_title=hooks.paper_title(), extensions=tuple(e.texts.get("extensions", ())))
    report.extra_sections += hooks.sections(report)
    report.extra_json.update(hooks.extra_json(report))
    return report


def table_main(number: int):
    """The ``main(argv, allow_unknown)`` of ``python -m pns_reproductions.table<number>``."""
    def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
        try:
            return run_table(number, argv, allow_unknown)
        except ConfigError as exc:
            print(f"pns reproduce {number}: error: {exc}", file=sys.stderr)
            return 2
    main.__doc__ = f"Table {number}: {experiment(number).description}"
    return main
