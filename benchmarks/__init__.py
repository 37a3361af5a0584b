"""Speed and memory benchmarks of PnS (see ``benchmarks/README.md``); each module runs with one command."""
