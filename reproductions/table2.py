"""Table 2: LAformer, +PnS, +map, +map+PnS (minADE_5 / minADE_10): how much of a map's gain does map-free PnS recover?

Its spec ``specs/table2.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 2`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(2)
if __name__ == "__main__":
    raise SystemExit(main())
