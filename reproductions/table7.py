"""Table 7: distance φ of the predecessor labels, L1 vs L2 (LAformer+PnS, minADE_10 / minFDE_10).

Vehicle data (default: Argoverse 1 at 2 Hz, see the protocol card); K = 2, λ = 0.5.
"""

from __future__ import annotations

import sys

from pns_reproductions.common import Effect, Variant, simple_vehicle_table

NUMBER = 7


def variants():
    return [Variant("L1", "L1", {"distance": "l1"}), Variant("L2", "L2", {"distance": "l2"})]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    effects = [Effect("L1 vs L2", m, "L2", "L1") for m in ("minADE_10", "minFDE_10")]
    return simple_vehicle_table(
        NUMBER, "Distance metric φ for predecessor identification", variants(), effects, argv, allow_unknown,
        ours="LAformer+PnS (map-free), φ in {L1, L2} for the Eq. 8 labels, K = 2, λ = 0.5",
        description=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
