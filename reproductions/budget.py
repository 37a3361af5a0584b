"""``pns reproduce budget``: :mod:`pns_plugin.experiments.budget`'s learning curves on Table 1's specs."""


def main(argv: list[str] | None = None) -> int:
    from pns_reproductions import tables

    from pns_plugin.experiments import budget

    return budget.main(argv, tables)
