"""Table 8: sensitivity to λ (weight of L_PnS), λ = 0.1, 0.5, 1 (LAformer+PnS, minADE_10 / minFDE_10).

Its spec ``specs/table8.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 8`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(8)
if __name__ == "__main__":
    raise SystemExit(main())
