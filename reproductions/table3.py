"""Table 3: GATraj+PnS against the literature on ETH/UCY (ADE_20 / FDE_20).

Its spec ``specs/table3.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 3`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(3)
if __name__ == "__main__":
    raise SystemExit(main())
