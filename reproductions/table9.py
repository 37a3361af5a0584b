"""Table 9 (appendix): parameters and inference time of LAformer+PnS vs LAformer+HD at batch 12 and 32.

Its spec ``specs/table9.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 9`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(9)
if __name__ == "__main__":
    raise SystemExit(main())
