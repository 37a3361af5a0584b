"""Wall-clock time of the data pipelines and smoke paths that the test suite exercises (never asserted there).

    python -m benchmarks.pipeline_timings            # default run (~5-10 min: includes the reproduction smokes)
    python -m benchmarks.pipeline_timings --smoke    # seconds (the cheap cases only, at small sizes)
    python -m benchmarks.pipeline_timings --only eth_ucy_univ_test_windows,world_2000_scenes

The tests check what these paths compute; how long they take is measured here instead (a timed assertion fails
by chance on a shared 2-core machine). Cases, each with the bound a test used to assert as its target:

- ``eth_ucy_univ_test_windows``: ``load_eth_ucy("univ", "test")`` from the CSVs, no cache (24,334 agents;
  formerly ``tests/test_eth_ucy.py``, < 5 s);
- ``laformer_pns_av1_3_samples``: three real Argoverse 1 sequences at 10 Hz read and collated, LAformer+PnS forward,
  backward and two eval forwards (formerly ``tests/test_laformer_adapter.py``, < 30 s);
- ``world_2000_scenes``: ``generate_world(WorldConfig(num_scenes=2000, seed=0))`` (formerly printed by
  ``tests/test_world.py``; no target);
- ``table2_smoke_<dataset>``: ``pns reproduce table2 --smoke --dataset <dataset>`` for each small map dataset
  (formerly ``tests/test_table2_maps.py``, < 300 s each; a larger figure means the smoke path trains for real);
- ``campaign_smoke``: ``pns reproduce campaign --smoke --jobs 2`` (formerly printed by ``tests/test_campaign.py``,
  the suite's budget < 60 s, a process start included here);
- ``reproduce_all_smoke``: ``pns reproduce all --smoke`` (formerly printed by ``tests/test_reproductions.py``; no
  target).

``--smoke`` runs the first three at small sizes (univ → hotel, one Argoverse 1 sequence, 200 scenes) and skips the
reproduction smokes. The reproduction cases run as ``python -m pns_plugin reproduce ...`` processes (the process
start is in their figure), at the headline thread setting only.
Each case: one warm-up call (except the reproduction smokes, which start from an empty run cache every time), then
``--repeats`` timed calls; medians.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

#: Small map datasets of Table 2 (the ones ``tests/test_table2_maps.py`` runs in smoke mode).
TABLE2_SMALL = ("av2_sensor", "nuscenes_scenarionet", "argoverse2", "argoverse1")
#: Case → (former test bound in seconds or None, runs in --smoke, reproduction smoke).
CASES: dict[str, tuple[float | None, bool, bool]] = {
    "eth_ucy_univ_test_windows": (5.0, True, False),
    "laformer_pns_av1_3_samples": (30.0, True, False),
    "world_2000_scenes": (None, True, False),
    **{f"table2_smoke_{key}": (300.0, False, True) for key in TABLE2_SMALL},
    "campaign_smoke": (60.0, False, True),
    "reproduce_all_smoke": (None, False, True),
}


def _eth_ucy(root: str, smoke: bool) -> Callable[[], Any]:
    from pns_plugin.data.pedestrian.eth_ucy import load_eth_ucy

    subset = "hotel" if smoke else "univ"
    return lambda: load_eth_ucy(subset, "test", data_root=root, use_cache=False, progress=False)


def _laformer_av1(root: str, smoke: bool) -> Callable[[], Any]:
    from pns_backbones.laformer import LAformer

    import pns_plugin
    from pns_plugin.data.vehicle.argoverse1 import argoverse1_dir, load_argoverse1_file
    from pns_plugin.data.vehicle.dataset import collate_vehicle

    files = sorted(Path(argoverse1_dir(root)).glob("*.csv"), key=lambda p: (len(p.stem), p.stem))[: 1 if smoke else 3]

    def run() -> None:
        samples = [load_argoverse1_file(path, rate_hz=10) for path in files]
        batch = collate_vehicle(samples)
        torch.manual_seed(0)
        model = pns_plugin.attach(LAformer(obs_len=20, pred_len=30))
        model(batch)["loss"].backward()
        model.eval()
        with torch.no_grad():
            model(batch)
            model(collate_vehicle(samples[:1]))

    return run


def _world(smoke: bool) -> Callable[[], Any]:
    from pns_plugin.data.world.config import WorldConfig
    from pns_plugin.data.world.generator import generate_world

    return lambda: generate_world(WorldConfig(num_scenes=200 if smoke else 2000, seed=0))


def _reproduction(name: str) -> Callable[[], Any]:
    """One ``pns reproduce ...`` process (benchmarks do not import ``pns_reproductions``; the process start, a few
    seconds, is part of the figure), into a fresh temporary results and work folder (so nothing is reused)."""

    def run() -> None:
        with tempfile.TemporaryDirectory(prefix="pns_pipeline_") as tmp:
            where = ["--out", str(Path(tmp) / "out"), "--work-dir", str(Path(tmp) / "runs")]
            if name.startswith("table2_smoke_"):
                args = ["2", "--smoke", "--dataset", name[len("table2_smoke_"):], *where]
            elif name == "campaign_smoke":
                args = ["campaign", "--smoke", "--jobs", "2", *where]
            else:
                args = ["all", "--smoke", *where]
            proc = subprocess.run([sys.executable, "-m", "pns_plugin", "reproduce", *args], cwd=common.REPO_ROOT,
                                  capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(f"{name}: exit status {proc.returncode}\n{(proc.stdout + proc.stderr)[-2000:]}")

    return run


def build(name: str, root: str, smoke: bool) -> Callable[[], Any]:
    if name == "eth_ucy_univ_test_windows":
        return _eth_ucy(root, smoke)
    if name == "laformer_pns_av1_3_samples":
        return _laformer_av1(root, smoke)
    if name == "world_2000_scenes":
        return _world(smoke)
    return _reproduction(name)


def time_case(fn: Callable[[], Any], repeats: int, warmup: bool) -> dict[str, Any]:
    if warmup:
        fn()
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - t0)
    return {**common.summarize(seconds), "seconds": seconds}


def markdown(payload: dict) -> str:
    lines = ["# Pipeline timings: the suite's data and smoke paths (formerly timed inside tests)", "",
             common.env_markdown(payload["environment"]), f"- headline: `threads={payload['headline_threads']}`", ""]
    for threads, res in payload["results"].items():
        lines += [f"## {threads}", ""]
        lines.append(common.md_table(["case", "median s", "min s", "n", "former test bound s"],
                                     [[name, r["median_ms"] / 1e3, r["min_ms"] / 1e3, r["n"],
                                       CASES[name][0] if CASES[name][0] is not None else "–"]
                                      for name, r in res.items()], digits=2))
        lines.append("")
    lines += ["## Targets", ""]
    lines.append(common.md_table(["target", "threads", "threshold", "value", "met"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   "yes" if t["met"] else "**no**"] for t in payload["targets"]], digits=2))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3, help="timed calls per case (1 with --smoke)")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(CASES)}")
    args = p.parse_args(argv)
    root = common.data_root(args.data_root)
    if not root:
        raise SystemExit("pipeline_timings needs the data root: --data-root or PNS_DATA_ROOT")
    os.environ["PNS_DATA_ROOT"] = root  # the reproduction scripts read it
    names = args.only.split(",") if args.only else [n for n, (_, cheap, _) in CASES.items() if cheap or not args.smoke]
    unknown = set(names) - set(CASES)
    if unknown:
        raise SystemExit(f"unknown case(s) {sorted(unknown)}; choose from {list(CASES)}")
    repeats = 1 if args.smoke else args.repeats
    t_start = time.perf_counter()
    results, envs = {}, []
    threads_list = common.thread_settings(args.threads, args.smoke)
    for threads in threads_list:
        common.set_threads(threads)
        envs.append(common.environment("cpu"))
        key = f"threads={threads}"
        results[key] = {}
        for name in names:
            bound, _, reproduction = CASES[name]
            if reproduction and threads != threads_list[0]:
                continue
            fn = build(name, root, args.smoke)
            results[key][name] = r = time_case(fn, 1 if reproduction else repeats, warmup=not reproduction)
            print(f"  {key} {name}: median {r['median_ms'] / 1e3:.2f} s (n = {r['n']})", flush=True)
    common.set_threads(common.DEFAULT_THREADS)
    targets = [{"target": f"{name} wall time (the bound a test used to assert)", "threads": threads,
                "threshold": f"< {CASES[name][0]:g} s", "value": r["median_ms"] / 1e3,
                "met": r["median_ms"] / 1e3 < CASES[name][0], "note": f"median of {r['n']} s"}
               for threads, res in results.items() for name, r in res.items()
               if CASES[name][0] is not None and not args.smoke]
    payload = {"benchmark": "pipeline_timings", "headline_threads": threads_list[0], "environment": envs,
               "config": {"repeats": repeats, "cases": names, "smoke": args.smoke},
               "results": results, "targets": targets, "wall_time_s": time.perf_counter() - t_start}
    payload["files"] = common.write_results("pipeline_timings", payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


if __name__ == "__main__":
    main()
