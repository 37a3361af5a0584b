"""Table 5: ablation of predecessor tracing (PT on = LAformer+PnS, PT off = LAformer), minADE/minFDE at K = 5 and 10.

Vehicle data (default: Argoverse 1 at 2 Hz, see the protocol card); LAformer with 10 modes so that
K = 5 and K = 10 are both meaningful (``--mode-models separate`` trains a 5-mode model for K = 5).
"""

from __future__ import annotations

import sys

from pns_reproductions.common import Effect, Variant, simple_vehicle_table

NUMBER = 5
METRICS = ("minADE_5", "minFDE_5", "minADE_10", "minFDE_10")


def variants():
    return [Variant("PT on", "PT on", {}), Variant("PT off", "PT off", None)]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    effects = [Effect("PT off vs PT on", m, "PT on", "PT off") for m in METRICS]
    return simple_vehicle_table(
        NUMBER, "Ablation of predecessor tracing (PT)", variants(), effects, argv, allow_unknown,
        ours="LAformer (map-free) with PnS (PT on: K = 2, λ = 0.5, φ = L2) and without (PT off)",
        description=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
