"""Table 10 (appendix): candidate thresholds, none vs 20 m + [-90°, 90°] field of view (LAformer+PnS, K = 10).

Its spec ``specs/table10.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 10`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(10)
if __name__ == "__main__":
    raise SystemExit(main())
