"""Label building: ``pns_plugin.core.labels.predecessor_labels`` vs a straightforward Python loop.

    python -m benchmarks.label_building           # default run (~1 min)
    python -m benchmarks.label_building --smoke   # seconds

Batches (the exact ``PnSInputs`` the adapters build, captured with a forward pre-hook on
``model.pns`` during a real forward pass):

- ``gatraj_zara2_train_b32``: 32 scenes of the ETH/UCY zara2 train split (GATraj protocol), every
  agent a successor, its 10 m box neighbours the candidates (T_f = 12, T_h = 8);
- ``laformer_av2_b32``: 32 Argoverse 2 samples, target = successor, the other agents the
  candidates, with trace and future masks (T_f = 30, T_h = 20);
- ``crowd_1000``: the 1,000-walker crowd of :mod:`benchmarks.scaling` (0.5 person/m²).

The reference (the target's "Python loop") is the textbook rule (Eq. 8) written in plain Python
over ``tolist()`` floats: for every successor and future step, scan its candidates and their valid
observed positions, keep the smallest distance (strict ``<``, so ties go to the earliest edge),
apply the future mask and the optional ``max_distance``. Both must give exactly the same labels
(asserted). Timing: interleaved, one loop call then a batch of vectorised calls, ``--loop-repeats``
times; medians. Second yardstick: :func:`labels_exhaustive`, the plain vectorised form (every
(pair, step, vertex) distance; the implementation before the branch-and-bound one), timed interleaved
with it (same labels asserted). For information only, the batches with at most 10,000 pairs are also
timed once against a loop with one small torch computation per (successor, step, candidate), the
shape such code often has (much slower than the plain-float loop, so the headline uses the plain-float
one).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks import common

TARGET_SPEEDUP = 50.0


def labels_loop(edges, successor_future, candidate_trace, candidate_trace_mask=None, future_mask=None,
                distance: str = "l2", max_distance: float | None = None) -> torch.Tensor:
    """Eq. 8 in plain Python: ``label[i, t] = argmin_p min_τ φ(Y_t^i − X_τ^p)`` (earliest edge on ties)."""
    num_succ, num_steps = successor_future.shape[0], successor_future.shape[1]
    succ, cand = edges.successor_index.tolist(), edges.candidate_index.tolist()
    future, trace = successor_future.tolist(), candidate_trace.tolist()
    tmask = candidate_trace_mask.tolist() if candidate_trace_mask is not None else None
    fmask = future_mask.tolist() if future_mask is not None else None
    per_successor: list[list[tuple[int, int]]] = [[] for _ in range(num_succ)]
    for e, (s, c) in enumerate(zip(succ, cand)):
        per_successor[s].append((e, c))
    labels = [[-1] * num_steps for _ in range(num_succ)]
    for s in range(num_succ):
        for t in range(num_steps):
            if fmask is not None and not fmask[s][t]:
                continue
            yx, yy = future[s][t]
            best, best_edge = math.inf, -1
            for e, c in per_successor[s]:
                for tau, (px, py) in enumerate(trace[c]):
                    if tmask is not None and not tmask[c][tau]:
                        continue
                    dx, dy = yx - px, yy - py
                    d = math.sqrt(dx * dx + dy * dy) if distance == "l2" else abs(dx) + abs(dy)
                    if d < best:
                        best, best_edge = d, e
            if best_edge >= 0 and (max_distance is None or best <= max_distance):
                labels[s][t] = best_edge
    return torch.tensor(labels, dtype=torch.long).reshape(num_succ, num_steps)


def labels_loop_torch(edges, successor_future, candidate_trace, candidate_trace_mask=None, future_mask=None,
                      distance: str = "l2", max_distance: float | None = None) -> torch.Tensor:
    """The same rule, looping in Python over successors, steps and candidates with one small torch
    computation per candidate (the shape such code often has in research repositories)."""
    num_succ, num_steps = successor_future.shape[0], successor_future.shape[1]
    per_successor: list[list[tuple[int, int]]] = [[] for _ in range(num_succ)]
    for e, (s, c) in enumerate(zip(edges.successor_index.tolist(), edges.candidate_index.tolist())):
        per_successor[s].append((e, c))
    labels = torch.full((num_succ, num_steps), -1, dtype=torch.long)
    for s in range(num_succ):
        for t in range(num_steps):
            if future_mask is not None and not bool(future_mask[s, t]):
                continue
            best, best_edge = math.inf, -1
            for e, c in per_successor[s]:
                points = candidate_trace[c]
                if candidate_trace_mask is not None:
                    points = points[candidate_trace_mask[c]]
                if points.shape[0] == 0:
                    continue
                diff = points - successor_future[s, t]
                d = float(diff.norm(dim=-1).min() if distance == "l2" else diff.abs().sum(-1).min())
                if d < best:
                    best, best_edge = d, e
            if best_edge >= 0 and (max_distance is None or best <= max_distance):
                labels[s, t] = best_edge
    return labels


@torch.no_grad()
def labels_exhaustive(edges, successor_future, candidate_trace, candidate_trace_mask=None, future_mask=None,
                      distance: str = "l2", max_distance: float | None = None) -> torch.Tensor:
    """The same rule, vectorised without pruning: every (pair, step, vertex) distance in ``[T_f, T_h, pairs]``
    blocks (pairs innermost), a dense first-minimum per successor. This was ``predecessor_labels`` before the
    branch-and-bound form (33b4850); it is the "best plain vectorised form" yardstick of this benchmark."""
    from pns_plugin.core.segment import SegmentLayout

    num_succ, num_steps = successor_future.shape[0], successor_future.shape[1]
    labels = successor_future.new_full((num_succ, num_steps), -1, dtype=torch.long)
    if edges.num_edges and candidate_trace.shape[1]:
        layout = SegmentLayout(edges.successor_index, num_succ)
        fx, fy = successor_future.permute(2, 1, 0).contiguous()  # [T_f, S]
        trace = candidate_trace
        if candidate_trace_mask is not None:
            trace = torch.where(candidate_trace_mask[..., None], trace, torch.full_like(trace, float("inf")))
        tx, ty = trace.permute(2, 1, 0).contiguous()  # [T_h, C]
        per_edge = max(num_steps * candidate_trace.shape[1], 1)
        for ch in layout.chunks(max((1 << 20) // per_edge, 1)):
            succ, cand = ch.take(edges.successor_index), ch.take(edges.candidate_index)
            dx = fx.index_select(1, succ)[:, None, :] - tx.index_select(1, cand)[None, :, :]  # [T_f, T_h, n]
            dy = fy.index_select(1, succ)[:, None, :] - ty.index_select(1, cand)[None, :, :]
            d = dx.mul_(dx).addcmul_(dy, dy) if distance == "l2" else dx.abs_().add_(dy.abs_())
            d = d.amin(dim=1).t()  # [n, T_f]
            nearest, cell = ch.dense(d, float("inf")).min(dim=1)
            lab = ch.edge_of_cell.gather(1, cell)
            keep = torch.isfinite(nearest)
            if max_distance is not None:
                keep &= (nearest.sqrt() if distance == "l2" else nearest) <= max_distance
            labels[ch.s0 : ch.s1] = lab.masked_fill(~keep, -1)
    if future_mask is not None:
        labels = labels.masked_fill(~future_mask.bool(), -1)
    return labels


def _capture(model, batch):
    """The PnSInputs of one forward pass of an attached model."""
    seen = {}
    handle = model.pns.register_forward_pre_hook(lambda _m, args: seen.setdefault("inputs", args[0]))
    try:
        with torch.inference_mode():
            model(batch)
    finally:
        handle.remove()
    return seen["inputs"]


def batches(root: str | None, seed: int, smoke: bool) -> dict[str, Any]:
    from pns_backbones.gatraj import GATraj
    from pns_backbones.laformer import LAformer

    import pns_plugin
    from benchmarks.latency import laformer_batches
    from benchmarks.scaling import crowd, pns_inputs
    from pns_plugin.data.pedestrian.eth_ucy import SceneDataset, collate_scenes, load_eth_ucy

    out = {}
    b = 4 if smoke else 32
    ws = load_eth_ucy("zara2", "train", "gatraj", root, progress=False)
    ds = SceneDataset(ws)
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(seed)).tolist()
    gbatch = collate_scenes([ds[i] for i in order[:b]], obs_len=ds.obs_len)
    torch.manual_seed(seed)
    out[f"gatraj_zara2_train_b{b}"] = _capture(pns_plugin.attach(GATraj()).eval(), gbatch)
    lbatches, _ = laformer_batches(root, [b], seed)
    torch.manual_seed(seed)
    out[f"laformer_av2_b{b}"] = _capture(pns_plugin.attach(LAformer(64, 5, 20, 30)).eval(), lbatches[b])
    n = 100 if smoke else 1000
    pos = crowd(n, 0.5, seed)
    inputs, _ = pns_inputs(pos, seed)
    inputs.successor_future = pos[:, 8:].contiguous()
    out[f"crowd_{n}"] = inputs
    return out


def run_case(inputs, cfg, vec_repeats: int, loop_repeats: int, torch_loop: bool) -> dict[str, Any]:
    from pns_plugin.core.labels import predecessor_labels

    args = (inputs.edges, inputs.successor_future, inputs.candidate_trace, inputs.candidate_trace_mask,
            inputs.future_mask, cfg.distance, cfg.label_max_distance)
    fast = predecessor_labels(*args)
    with torch.inference_mode():
        for _ in range(3):
            predecessor_labels(*args)
    if not torch.equal(fast, labels_exhaustive(*args)):
        raise AssertionError("predecessor_labels and the exhaustive vectorised form disagree")
    vec, loop, exhaustive = [], [], []
    per_round = max(vec_repeats // max(loop_repeats, 1), 1)
    for r in range(loop_repeats):  # interleaved: one loop call, then a batch of vectorised calls
        t0 = time.perf_counter()
        slow = labels_loop(*args)
        loop.append(time.perf_counter() - t0)
        if r == 0 and not torch.equal(fast, slow):
            bad = int((fast != slow).sum())
            raise AssertionError(f"predecessor_labels and the Python loop disagree on {bad} of {fast.numel()} labels")
        both = common.interleaved({"v": lambda: predecessor_labels(*args), "x": lambda: labels_exhaustive(*args)},
                                  warmup=0, min_repeats=per_round, max_repeats=per_round, budget_s=1e9)
        vec += both["v"]
        exhaustive += both["x"]
    v, lp, ex = common.summarize(vec), common.summarize(loop), common.summarize(exhaustive)
    e = inputs.edges
    out = {"successors": e.num_successors, "candidates": e.num_candidates, "pairs": e.num_edges,
           "future_steps": int(inputs.successor_future.shape[1]), "trace_steps": int(inputs.candidate_trace.shape[1]),
           "labelled_steps": int((fast >= 0).sum()), "same_labels": True,
           "vectorised": v, "python_loop": lp, "speedup": lp["median_ms"] / v["median_ms"],
           "exhaustive_vectorised": ex, "speedup_vs_exhaustive": common.ratio(exhaustive, vec)["paired_median_ratio"]}
    if torch_loop:
        t0 = time.perf_counter()
        slow = labels_loop_torch(*args)
        out["torch_op_loop"] = common.summarize([time.perf_counter() - t0])
        out["torch_op_loop_same_labels"] = bool(torch.equal(fast, slow))
        out["speedup_vs_torch_op_loop"] = out["torch_op_loop"]["median_ms"] / v["median_ms"]
    return out


def markdown(payload: dict) -> str:
    lines = ["# Label building: `predecessor_labels` vs a Python loop (same labels asserted)", "",
             common.env_markdown(payload["environment"]), f"- headline: `threads={payload['headline_threads']}`", ""]
    for threads, res in payload["results"].items():
        lines += [f"## {threads}", ""]
        rows = [[name, r["successors"], r["pairs"], f"{r['future_steps']} / {r['trace_steps']}",
                 r["vectorised"]["median_ms"], r["python_loop"]["median_ms"], r["speedup"],
                 r["exhaustive_vectorised"]["median_ms"], r["speedup_vs_exhaustive"],
                 r["torch_op_loop"]["median_ms"] if "torch_op_loop" in r else "–",
                 r["speedup_vs_torch_op_loop"] if "torch_op_loop" in r else "–"] for name, r in res.items()]
        lines.append(common.md_table(["batch", "successors", "pairs", "T_f / T_h", "predecessor_labels ms",
                                      "Python loop ms", "speed-up", "exhaustive vectorised ms",
                                      "speed-up vs exhaustive", "torch-op loop ms", "speed-up vs torch-op loop"],
                                     rows, digits=3))
        lines.append("")
    lines += ["## Targets", ""]
    lines.append(common.md_table(["target", "threads", "threshold", "value", "met"],
                                 [[t["target"], str(t["threads"]), t["threshold"], t["value"],
                                   "yes" if t["met"] else "**no**"] for t in payload["targets"]], digits=1))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = common.base_parser(__doc__.splitlines()[0])
    p.add_argument("--vec-repeats", type=int, default=50)
    p.add_argument("--loop-repeats", type=int, default=3)
    p.add_argument("--no-torch-loop", action="store_true", help="skip the per-candidate torch-op loop reference")
    p.add_argument("--name", default="label_building")
    args = p.parse_args(argv)
    if args.smoke:
        args.vec_repeats, args.loop_repeats = 5, 1
    from pns_plugin import PnSConfig

    cfg = PnSConfig()
    t_start = time.perf_counter()
    cases = batches(common.data_root(args.data_root), args.seed, args.smoke)
    results, envs = {}, []
    threads_list = common.thread_settings(args.threads, args.smoke)
    for threads in threads_list:
        common.set_threads(threads)
        envs.append(common.environment("cpu"))
        key = f"threads={threads}"
        results[key] = {}
        for name, inputs in cases.items():
            torch_loop = not args.no_torch_loop and inputs.edges.num_edges <= 10_000 and threads == threads_list[0]
            results[key][name] = r = run_case(inputs, cfg, args.vec_repeats, args.loop_repeats, torch_loop)
            print(f"  {key} {name}: pairs {r['pairs']}, vectorised {r['vectorised']['median_ms']:.3f} ms, loop "
                  f"{r['python_loop']['median_ms']:.1f} ms, x{r['speedup']:.0f}", flush=True)
    common.set_threads(common.DEFAULT_THREADS)
    targets = [{"target": f"label building speed-up over the Python loop, {name}", "threads": threads,
                "threshold": f">= {TARGET_SPEEDUP:g}x", "value": r["speedup"], "met": r["speedup"] >= TARGET_SPEEDUP,
                "vs_exhaustive_vectorised": r["speedup_vs_exhaustive"],
                "note": f"{r['vectorised']['median_ms']:.2f} ms for {r['pairs']:,} pairs x {r['future_steps']} steps "
                        f"x {r['trace_steps']} vertices; {r['speedup_vs_exhaustive']:.2f}x the exhaustive vectorised "
                        "form"}
               for threads, res in results.items() for name, r in res.items()]
    payload = {"benchmark": "label_building", "headline_threads": threads_list[0], "environment": envs,
               "config": {"vec_repeats": args.vec_repeats, "loop_repeats": args.loop_repeats, "distance": cfg.distance,
                          "label_max_distance": cfg.label_max_distance, "smoke": args.smoke},
               "results": results, "targets": targets, "wall_time_s": time.perf_counter() - t_start}
    payload["files"] = common.write_results(args.name, payload, markdown(payload), Path(args.out))
    print(markdown(payload))
    return payload


if __name__ == "__main__":
    main()
