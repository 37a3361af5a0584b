"""``pns reproduce verify``: :mod:`pns_plugin.experiments.verify` on the paper's run store, with its ledger."""

from pns_plugin.experiments.verify import choose_records, compare_numbers, verify_record  # noqa: F401


def main(argv: list[str] | None = None) -> int:
    """``pns reproduce verify [RECORD ...] [--sample N [--seed S] [--max-wall S] | --per-family]``."""
    from pns_reproductions.fingerprint import ledger
    from pns_reproductions.tables import DEFAULT_RESULTS, portable_argv

    from pns_plugin.experiments import verify

    return verify.main(argv, DEFAULT_RESULTS / "runs", DEFAULT_RESULTS / "verify.json", ledger().numerics,
                       command=lambda a: " ".join(["pns reproduce verify", *portable_argv(a)]))
