"""Table 7: distance φ of the predecessor labels, L1 vs L2 (LAformer+PnS, minADE_10 / minFDE_10).

Its spec ``specs/table7.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 7`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(7)
if __name__ == "__main__":
    raise SystemExit(main())
