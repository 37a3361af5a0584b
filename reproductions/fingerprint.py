"""``pns reproduce fingerprint``: the library's numerics fingerprint (:mod:`pns_plugin.experiments.fingerprint`) on
the paper's run store (``results/runs``), with its ledger committed beside it (:data:`LEDGER`)."""

from pathlib import Path

from pns_plugin.experiments import fingerprint as _fingerprint
from pns_plugin.experiments.fingerprint import *  # noqa: F403 (the names this module always had)
from pns_plugin.experiments.fingerprint import PACKAGES, Ledger  # noqa: F401

#: The ledger of comparisons (committed with the results).
LEDGER = Path(__file__).resolve().parent / "results" / "fingerprints.json"


def ledger() -> Ledger:
    """The committed ledger, read once per call."""
    return Ledger.read(LEDGER)


def main(argv: list[str] | None = None) -> int:
    """``pns reproduce fingerprint --against COMMIT [--jobs 2] [--store DIR] [--ledger FILE] [--no-write]``."""
    return _fingerprint.main(argv, store=LEDGER.parent / "runs", ledger=LEDGER)
