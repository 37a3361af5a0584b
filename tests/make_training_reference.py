"""Writes ``tests/data/training_reference.pt``: the plain backbones' losses, gradients and outputs on fixed
real batches, frozen at the commit that introduced the fast training paths (issue 12).

    PNS_DATA_ROOT=/work/shared/data python tests/make_training_reference.py

Run once, at the commit *before* the optimisations (33b4850); ``tests/test_training_equivalence.py``
compares the current code against the file. The batches themselves are stored, so the test does not
depend on the data loaders. Gradients are stored as, per parameter, the norm and the dot product with a
fixed random vector (seeded by the parameter's position in ``named_parameters``).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import torch

OUT = Path(__file__).resolve().parent / "data" / "training_reference.pt"


def grad_summary(model: torch.nn.Module) -> dict[str, tuple[float, float]]:
    out = {}
    for i, (name, p) in enumerate(model.named_parameters()):
        g = p.grad if p.grad is not None else torch.zeros_like(p)
        probe = torch.randn(p.numel(), generator=torch.Generator().manual_seed(1000 + i), dtype=torch.float64)
        out[name] = (float(g.double().norm()), float(g.double().flatten() @ probe))
    return out


def scene_batch_dict(b) -> dict:
    return {"positions": b.positions, "batch": b.batch, "num_scenes": b.num_scenes, "obs_len": b.obs_len}


def vehicle_batch_dict(b) -> dict:
    keys = ("agents", "agent_mask", "agent_type", "future", "future_mask", "origin", "rotation", "lanes",
            "lane_mask", "lane_attrs")
    return {k: getattr(b, k) for k in keys}


def run(model, batch, seed: int = 123) -> dict:
    model.train()
    model.zero_grad(set_to_none=True)
    torch.manual_seed(seed)
    out = model(batch)
    out["loss"].backward()
    keys = [k for k in ("loss", "reg", "cls", "lane_loss", "refine_loss", "heading_loss") if k in out]
    return {"losses": {k: float(out[k]) for k in keys}, "grads": grad_summary(model)}


def evaluate(model, batch) -> dict:
    model.eval()
    with torch.no_grad():
        out = model(batch)
    return {k: out[k].clone() for k in ("loc", "scale", "pi")}


def main() -> None:
    torch.set_num_threads(1)
    from pns_backbones.gatraj import GATraj
    from pns_backbones.laformer import LAformer

    from pns_plugin.data.pedestrian.eth_ucy import SceneDataset, collate_scenes, load_eth_ucy
    from pns_plugin.data.vehicle.argoverse2 import DATASET_DIR, multi_target_samples
    from pns_plugin.data.vehicle.dataset import collate_vehicle

    root = os.environ["PNS_DATA_ROOT"]
    windows = load_eth_ucy("zara2", "train", "gatraj", root, progress=False)
    ds = SceneDataset(windows, name="eth_ucy/zara2/train")
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(0)).tolist()
    big = collate_scenes([ds[i] for i in order[:32]], obs_len=ds.obs_len)
    small = collate_scenes([ds[i] for i in order[32:40]], obs_len=ds.obs_len)
    samples = []
    for parquet in sorted((Path(root) / DATASET_DIR).glob("*/scenario_*.parquet")):
        samples += multi_target_samples(parquet.parent)
    vb = collate_vehicle(samples[:12])

    ref: dict = {"commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                          cwd=Path(__file__).parent).stdout.strip(),
                 "gatraj_batch": scene_batch_dict(big), "gatraj_eval_batch": scene_batch_dict(small),
                 "laformer_batch": vehicle_batch_dict(vb), "models": {}}
    for published in (False, True):
        torch.manual_seed(0)
        model = GATraj(published_attention=published)
        ref["models"][f"gatraj_published={published}"] = {**run(model, big), "eval": evaluate(model, small)}
    for use_map, refinement in ((False, False), (True, False), (False, True)):
        torch.manual_seed(0)
        model = LAformer(use_map=use_map, refinement=refinement)
        ref["models"][f"laformer_map={use_map}_refinement={refinement}"] = {**run(model, vb),
                                                                           "eval": evaluate(model, vb)}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ref, OUT)
    print(OUT, OUT.stat().st_size, {k: v["losses"] for k, v in ref["models"].items()})


if __name__ == "__main__":
    main()
