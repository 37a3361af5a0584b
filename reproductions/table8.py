"""Table 8: sensitivity to λ (weight of L_PnS), λ = 0.1, 0.5, 1 (LAformer+PnS, minADE_10 / minFDE_10).

Vehicle data (default: Argoverse 1 at 2 Hz, see the protocol card); K = 2, φ = L2.
"""

from __future__ import annotations

import sys

from pns_reproductions.common import Effect, Variant, simple_vehicle_table

NUMBER = 8
LAMBDAS = ((0.1, "lambda=0.1"), (0.5, "lambda=0.5"), (1.0, "lambda=1"))


def variants():
    return [Variant(label, label, {"loss_weight": lam}) for lam, label in LAMBDAS]


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    effects = [Effect(f"{label} vs lambda=0.5", m, "lambda=0.5", label)
               for _, label in (LAMBDAS[0], LAMBDAS[2]) for m in ("minADE_10", "minFDE_10")]
    return simple_vehicle_table(
        NUMBER, "Sensitivity to λ in L = λ·L_PnS + L_cls + L_NLL", variants(), effects, argv, allow_unknown,
        ours="LAformer+PnS (map-free), λ in {0.1, 0.5, 1}, K = 2, φ = L2",
        description=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
