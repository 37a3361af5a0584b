"""Table 1: GATraj vs GATraj+PnS on ETH/UCY (minADE_20 / minFDE_20 per held-out subset, and the improvement).

Its spec ``specs/table1.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 1`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(1)
if __name__ == "__main__":
    raise SystemExit(main())
