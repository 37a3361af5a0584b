"""Table 4: LAformer+PnS (and +HD) against AgentFormer, SG-Net and LBA on nuScenes (minADE_5/10, minFDE_1).

Its spec ``specs/table4.toml`` on the library's runner (hooks: ``hooks.py``); ``pns reproduce 4`` runs the same."""
from pns_reproductions.tables import table_main

main = table_main(4)
if __name__ == "__main__":
    raise SystemExit(main())
