"""``pns probe``: where predecessors exist in a dataset — probe.json, a markdown block and a figure, no training."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

__all__ = ["add_arguments", "run_cli", "plot_probe", "write_probe"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The probe's own flags (the data flags are ``pns train``'s, added by the caller)."""
    g = p.add_argument_group("probe")
    g.add_argument("--split", default="test", help="train, val or test (default test)")
    g.add_argument("--out", default=None, help="folder for probe.json, probe.md, probe.png "
                                               "(default probe_<dataset>[_<subset>]_<split>)")
    g.add_argument("--distance", default="l2", choices=["l2", "l1"], help="φ of the labels (Eq. 8)")
    g.add_argument("--forms", nargs="+", default=["vertices", "polyline"], choices=["vertices", "polyline"],
                   help="trace forms of Eq. 8 measured: vertices (the paper) and polyline (the extension)")
    g.add_argument("--exchange-candidates", action="store_true",
                   help="negative control: give every successor the candidates of another scene's successor first")
    g.add_argument("--neighbor-threshold", type=float, default=10.0,
                   help="scene data: GATraj's neighbour box half-width in metres (default 10)")
    g.add_argument("--max-distance", type=float, default=None, help="candidate filter, metres (Table 10: 20)")
    g.add_argument("--fov-deg", type=float, default=None, help="candidate filter, full field of view (Table 10: 180)")
    g.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples of P(real < null)")
    g.add_argument("--seed", type=int, default=0, help="DataSpec seed (the generated world follows it)")
    g.add_argument("--world-overrides", default=None, metavar="JSON",
                   help='generated world: WorldConfig fields as a JSON object, e.g. \'{"no_predecessor_prob": 0.5}\' '
                        "(--world-scenes is added on top); `demo` is the demo's world "
                        "(pns_plugin.apps.demo.DEMO_WORLD, 1,200 training scenes unless --world-scenes)")
    g.add_argument("--no-progress", dest="progress", action="store_false")


def _spec(args: argparse.Namespace):
    from pns_plugin.data.spec import DataSpec

    chosen_map = {} if args.map is None else {"map": None if args.map == "none" else args.map}
    world = _world_overrides(args.world_overrides)
    if args.world_scenes is not None:
        world["num_scenes"] = args.world_scenes
    return DataSpec(args.dataset, args.subset, args.protocol, args.data_root, args.batch_size or 64, args.min_agents,
                    args.rate_hz, args.limit, world, targets=args.targets, nuscenes_version=args.nuscenes_version,
                    num_workers=args.num_workers, seed=args.seed, val_fraction=args.val_fraction, **chosen_map)


def _world_overrides(text: str | None) -> dict[str, Any]:
    """``--world-overrides``: ``{}``, the demo's world, or a JSON object (a one-line error otherwise)."""
    if text is None:
        return {}
    if text == "demo":
        from pns_plugin.apps.demo import DEMO_WORLD

        return {**DEMO_WORLD, "num_scenes": 1200}
    from pns_plugin.core.errors import ConfigError

    try:
        value = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"--world-overrides must be a JSON object of WorldConfig fields or 'demo': {exc}") from None
    if not isinstance(value, dict):
        raise ConfigError(f"--world-overrides must be a JSON object of WorldConfig fields, got {text!r}")
    return value


def run_cli(args: argparse.Namespace) -> int:
    """``pns probe``: run :func:`~pns_plugin.engine.probe.probe`, write the three files, print the markdown."""
    from pns_plugin.core.errors import ConfigError
    from pns_plugin.engine.probe import probe

    if args.resamples < 1:
        raise ConfigError(f"--resamples must be >= 1, got {args.resamples}")
    if args.batch_size is not None and args.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.neighbor_threshold < 0:
        raise ConfigError(f"--neighbor-threshold must be >= 0 metres, got {args.neighbor_threshold}")
    spec = _spec(args)
    fov = math.radians(args.fov_deg) if args.fov_deg else None
    report = probe(spec, args.split, distance=args.distance, forms=tuple(dict.fromkeys(args.forms)),
                   exchange=args.exchange_candidates, neighbor_threshold=args.neighbor_threshold,
                   max_distance=args.max_distance, field_of_view=fov, resamples=args.resamples, seed=0,
                   progress=args.progress)
    default = f"probe_{spec.dataset}" + (f"_{spec.subset}" if spec.dataset == "eth_ucy" else "") + f"_{args.split}"
    out = Path(args.out or default)
    paths = write_probe(report, out)
    print(report.markdown())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def write_probe(report, out: str | Path) -> list[Path]:
    """``out/probe.json``, ``out/probe.md`` and ``out/probe.png`` (each written atomically)."""
    from pns_plugin.utils.atomic import atomic_write_text

    out = Path(out)
    payload = report.to_dict() if hasattr(report, "to_dict") else dict(report)
    md = report.markdown() if hasattr(report, "markdown") else ""
    paths = [atomic_write_text(out / "probe.json", json.dumps(payload, indent=1, default=str) + "\n"),
             atomic_write_text(out / "probe.md", md)]
    paths.append(Path(plot_probe(payload, out / "probe.png")))
    return paths


def plot_probe(payload: dict[str, Any], path: str | Path) -> str:
    """The probe's figure from its ``probe.json`` content: the d* CDF, real against null, per trace form
    (left); the trivial tracers' accuracies side by side (right)."""
    from pns_plugin.apps.viz import _pyplot, save_figure

    plt = _pyplot()
    forms = payload["forms"]
    fig, (ax_cdf, ax_bar) = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = {"vertices": "-", "polyline": ":"}
    colours = {"real": "#1f77b4", "null": "#7f7f7f"}
    top = 0.0
    for form, m in forms.items():
        for which in ("real", "null"):
            curve = m["cdf"][which]
            if curve:
                ys = [i / (len(curve) - 1) for i in range(len(curve))]
                ax_cdf.plot(curve, ys, styles.get(form, "--"), color=colours[which], label=f"{which} ({form})")
                top = max(top, curve[int(0.95 * (len(curve) - 1))])
    for thr in payload["declared"]["thresholds_m"]:
        ax_cdf.axvline(thr, color="#cccccc", lw=0.8, zorder=0)
    ax_cdf.set_xlim(0, max(top, 2.5))
    ax_cdf.set_xlabel("d* (m): distance from Y_t to the nearest candidate trace")
    ax_cdf.set_ylabel("fraction of future steps")
    vert = forms.get("vertices") or next(iter(forms.values()))
    ax_cdf.set_title(f"P(real < null) = {vert['p_real_below_null']:.3f} "
                     f"[{vert['p_ci95'][0]:.3f}, {vert['p_ci95'][1]:.3f}]: {payload['verdict']}")
    ax_cdf.legend(fontsize=8, loc="lower right")
    names = list(payload["declared"]["tracers"])
    width = 0.8 / max(1, len(forms))
    for k, (form, m) in enumerate(forms.items()):
        xs = [i + (k - (len(forms) - 1) / 2) * width for i in range(len(names))]
        vals = [m["tracers"][n] for n in names]
        bars = ax_bar.bar(xs, vals, width, label=form, color=["#1f77b4", "#ff7f0e"][k % 2])
        for b, v in zip(bars, vals):
            ax_bar.text(b.get_x() + b.get_width() / 2, v + 0.01, f"{v:.2f}", ha="center", fontsize=7)
    ax_bar.set_xticks(range(len(names)))
    ax_bar.set_xticklabels([n.replace("_", " ") for n in names])
    ax_bar.set_ylim(0, 1.05)
    ax_bar.set_ylabel("top-1 accuracy against the Eq. 8 labels")
    ax_bar.set_title("trivial tracers")
    ax_bar.legend(fontsize=8)
    fig.suptitle(f"pns probe: {payload['dataset']}, {payload['split']} split")
    fig.tight_layout()
    return save_figure(fig, path)
