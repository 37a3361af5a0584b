"""Table 5: ablation of predecessor tracing (PT on = LAformer+PnS, PT off = LAformer), minADE/minFDE at K = 5 and 10.

Its spec ``specs/table5.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 5`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(5)
if __name__ == "__main__":
    raise SystemExit(main())
