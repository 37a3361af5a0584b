"""Table 6: number of top predecessors k = 1, 2, 3 (LAformer+PnS, minADE_10 / minFDE_10).

Vehicle data (default: Argoverse 1 at 2 Hz, see the protocol card); everything else at the paper's
defaults (λ = 0.5, φ = L2).
"""

from __future__ import annotations

import sys

from pns_reproductions.common import Effect, Variant, simple_vehicle_table

NUMBER = 6


def variants():
    return [Variant(f"k={k}", f"k={k}", {"top_k": k}) for k in (1, 2, 3)]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    effects = [Effect(f"k={k} vs k=2", m, "k=2", f"k={k}") for k in (1, 3) for m in ("minADE_10", "minFDE_10")]
    return simple_vehicle_table(
        NUMBER, "Number of top predecessors k", variants(), effects, argv, allow_unknown,
        ours="LAformer+PnS (map-free), K = top_k in {1, 2, 3}, λ = 0.5, φ = L2",
        description=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
