"""Table 10 (appendix): candidate thresholds, none vs 20 m + [-90°, 90°] field of view (LAformer+PnS, K = 10).

The thresholded rows (as ``PnSConfig.paper_thresholds()``) keep only candidates within 20 m (L2, at
the current step) and within ±90° of the successor's heading; a successor left without candidates
falls back to the empty-predecessor token. Vehicle data (default: Argoverse 1 at 2 Hz, see the protocol card).
"""

from __future__ import annotations

import math
import sys

from pns_reproductions.common import Effect, Variant, simple_vehicle_table

NUMBER = 10
#: The paper's distance threshold (metres), with a field of view of [-90°, 90°].
THRESHOLD_M = 20.0


def variants():
    return [Variant("no threshold", "no threshold", {}),
            Variant("threshold", "threshold", {"max_distance": THRESHOLD_M, "field_of_view": math.pi})]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    effects = [Effect("threshold vs none", m, "no threshold", "threshold") for m in ("minADE_10", "minFDE_10")]
    return simple_vehicle_table(
        NUMBER, "Distance / angle thresholds for candidate predecessors", variants(), effects, argv, allow_unknown,
        ours="LAformer+PnS (map-free), K = 2, λ = 0.5, φ = L2, without / with the 20 m and ±90° candidate filter",
        description=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
