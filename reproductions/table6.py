"""Table 6: number of top predecessors k = 1, 2, 3 (LAformer+PnS, minADE_10 / minFDE_10).

Its spec ``specs/table6.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 6`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(6)
if __name__ == "__main__":
    raise SystemExit(main())
