"""``pns reproduce probes``: ``pns probe`` on every dataset and split the evidence uses, with commands and commit.

Each probe is one ``pns probe`` command (:data:`PROBES`), run in this process with the data at
``PNS_DATA_ROOT``; its ``probe.json`` / ``probe.md`` / ``probe.png`` go to ``<out>/<name>/``, and the JSON gains
``command`` (the ``pns probe`` line, no data root) and ``provenance`` (commit, clean tree). ``<out>/README.md``
tabulates the verdicts. Like every results script it refuses a dirty tree unless ``--allow-dirty``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from pns_reproductions.tables import DirtyTreeError, check_tree

from pns_plugin.experiments.provenance import stamp as provenance_stamp

__all__ = ["PROBES", "OUT", "main", "index_markdown"]

#: The folder the committed probes live in.
OUT = Path(__file__).resolve().parent / "results" / "probes" / "predecessor"
#: ``name → (what it is, pns probe arguments)``: the splits the evidence evaluates on, and the two calibrations.
PROBES: dict[str, tuple[str, list[str]]] = {
    **{f"eth_ucy_{s}_test": (f"ETH/UCY {s}, GATraj protocol, test", ["--dataset", "eth_ucy", "--subset", s,
                                                                         "--protocol", "gatraj"])
       for s in ("eth", "hotel", "univ", "zara1", "zara2")},
    **{f"argoverse1_{t}_{hz}hz_test": (f"Argoverse 1, {t} targets, {hz} Hz, test",
                                       ["--dataset", "argoverse1", "--targets", t, "--rate-hz", str(hz)])
       for t in ("focal", "all") for hz in (2, 10)},
    "av2_sensor_test": ("Argoverse 2 sensor logs (all vehicles), test", ["--dataset", "av2_sensor"]),
    "nuscenes_mini_test": ("nuScenes v1.0-mini (ScenarioNet), test", ["--dataset", "nuscenes_scenarionet"]),
    "world_demo_test": ("the demo's predecessor world (the evidence's; 1,200 training scenes), test",
                        ["--dataset", "world", "--world-overrides", "demo"]),
    "world_demo_exchanged_test": ("the same world, candidates exchanged across scenes (negative control), test",
                                  ["--dataset", "world", "--world-overrides", "demo", "--exchange-candidates"]),
    "world_test": ("the generated world at its defaults (1,000 training scenes), test", ["--dataset", "world"]),
    "world_exchanged_test": ("the default world, candidates exchanged across scenes, test",
                             ["--dataset", "world", "--exchange-candidates"]),
}


def _row(name: str, what: str, payload: dict[str, Any]) -> str:
    v = payload["forms"]["vertices"]
    poly = payload["forms"].get("polyline", {})
    t = v["tracers"]
    lo, hi = v["p_ci95"]
    return (f"| [{name}]({name}/probe.md) | {what} | **{v['verdict']}** | {poly.get('verdict', '-')} | "
            f"{v['p_real_below_null']:.3f} [{lo:.3f}, {hi:.3f}] | {v['under_threshold']['1']['excess']:+.3f} | "
            f"{t['cv_eq8']:.3f} | {t['chance']:.3f} | {t['nearest_now']:.3f} | {t['nearest_ahead']:.3f} | "
            f"{v['label_stability']:.3f} | {v['d_star']['q50']:.2f} |")


def index_markdown(out: Path) -> str:
    """``README.md`` of the probes folder: one row per probe found in ``out``."""
    from pns_plugin.engine.probe import PREDECESSOR_THRESHOLD, VERDICT_RULES

    rows, commits = [], set()
    for name, (what, _) in PROBES.items():
        path = out / name / "probe.json"
        if path.is_file():
            payload = json.loads(path.read_text())
            rows.append(_row(name, what, payload))
            commits.add((payload.get("provenance") or {}).get("commit", "unknown")[:7])
    lines = [
        "# Where predecessors exist: `pns probe` on the evidence's datasets",
        "",
        "Made by `pns reproduce probes` (each folder's `probe.json` holds its own `pns probe` command and "
        f"commit: {', '.join(sorted(commits)) or '-'}); how to read them: [docs/probe.md](../../../../docs/probe.md).",
        "Vertex form (Eq. 8 as the paper and training use it) unless a column says polyline; tracer accuracies are "
        "top-1 against the Eq. 8 labels.",
        "",
        f"Verdict rules: **present** if {VERDICT_RULES['present']}; **absent** if {VERDICT_RULES['absent']}; "
        f"**weak** otherwise. Excess: the fraction of future steps with d* ≤ {PREDECESSOR_THRESHOLD:g} m, real minus "
        "null.",
        "",
        "| probe | data | verdict | polyline verdict | P(real d* < null d*) [95 % CI] | excess ≤ 1 m | CV-Eq.8 | "
        "chance | nearest now | nearest ahead | label stability | d* median (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pns reproduce probes", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(OUT), help="folder of the probes (default: reproductions/results/probes/"
                                                   "predecessor)")
    p.add_argument("--only", nargs="+", default=None, choices=sorted(PROBES), metavar="NAME",
                   help="run these probes only (the index lists every probe found in --out)")
    p.add_argument("--allow-dirty", action="store_true", help="write from a dirty tree (stamped in each file)")
    args = p.parse_args(argv)
    try:
        args.tree = check_tree(args)
    except DirtyTreeError as exc:
        return int(exc.args[0]) if exc.args else 2
    from pns_plugin.apps.cli import main as pns
    from pns_plugin.utils.atomic import atomic_write_text

    out = Path(args.out)
    stamp = provenance_stamp(args.tree, args.allow_dirty)
    for name in args.only or list(PROBES):
        _, flags = PROBES[name]
        argv_probe = ["probe", *flags, "--out", str(out / name), "--no-progress"]
        print(f"== {name}: pns {shlex.join(argv_probe[:-3])}", flush=True)
        rc = pns(argv_probe)
        if rc:
            print(f"pns reproduce probes: {name} failed (exit {rc})", file=sys.stderr)
            return rc
        path = out / name / "probe.json"
        payload = json.loads(path.read_text())
        payload = {"command": "pns " + shlex.join(["probe", *flags, "--out", name]), "provenance": stamp, **payload}
        atomic_write_text(path, json.dumps(payload, indent=1, default=str) + "\n")
    atomic_write_text(out / "README.md", index_markdown(out))
    print(f"wrote {out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
