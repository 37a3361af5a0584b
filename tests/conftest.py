"""Suite-wide settings: one intra-op thread per test process (the CI machine has 2 cores and small
tensors gain nothing from intra-op threads; parallel test processes would otherwise contend), and the
data-root policy of every real-data test (fixtures ``data_root`` and ``dataset_dir``, below)."""

import os
import pathlib

import pytest
import torch

torch.set_num_threads(int(os.environ.get("PNS_TEST_THREADS", "1")))


# ---------------------------------------------------------------------------------------------------------------
# The data-root policy (issue 40), in this one place: a test that needs a real dataset SKIPS only when no data root
# is given at all (PNS_DATA_ROOT unset or empty); a data root that is given but is not a folder, or that lacks the
# dataset folder the test names, FAILS with a message naming the path (a misnamed folder never turns into a skip).
# Use the fixtures `data_root` (the root) and `dataset_dir` (`dataset_dir("eth_ucy_srlstm")` → that folder), or
# mark a test `@pytest.mark.usefixtures("data_root")`. Loaders that raise are never caught into a skip.
# ---------------------------------------------------------------------------------------------------------------
DATA_ROOT_ENV = "PNS_DATA_ROOT"


def require_data_root() -> pathlib.Path:
    """``$PNS_DATA_ROOT`` as a folder: skip when it is unset or empty, fail when it is set but not a folder."""
    root = os.environ.get(DATA_ROOT_ENV, "")
    if not root:
        pytest.skip(f"{DATA_ROOT_ENV} is not set: it names the folder holding the datasets (e.g. ../shared/data)")
    path = pathlib.Path(root).expanduser()
    if not path.is_dir():
        pytest.fail(f"{DATA_ROOT_ENV}={root} is given but is not a folder: expected the folder holding the datasets",
                    pytrace=False)
    return path


def require_dataset(name: str) -> pathlib.Path:
    """``$PNS_DATA_ROOT/<name>``: skip only without a data root; fail when the folder is missing."""
    root = require_data_root()
    path = root / name
    if not path.is_dir():
        present = sorted(p.name for p in root.iterdir() if p.is_dir())
        pytest.fail(f"{DATA_ROOT_ENV}={root} has no dataset folder {name}/ (folders there: {present}); a misnamed or "
                    "missing dataset is a failure, not a skip", pytrace=False)
    return path


@pytest.fixture(scope="session")
def data_root() -> pathlib.Path:
    """The data root (:func:`require_data_root`)."""
    return require_data_root()


@pytest.fixture(scope="session")
def dataset_dir():
    """``dataset_dir(name)`` → the dataset folder (:func:`require_dataset`)."""
    return require_dataset


# ---- hypothesis profiles (data-honesty block; keep other conftest edits outside it) -------------------
# "pns" (the default): derandomised, so each property test draws the same examples on every run and CI
# cannot pass or fail by chance; the examples change only with the test's code or the hypothesis version.
# A derandomised run needs no examples database (hypothesis ignores one), so nothing is written under
# .hypothesis/; regressions are pinned as @example(...) on their test, which any profile runs first.
# No deadline and no too_slow health check: both are wall-clock limits, which a loaded 2-core machine
# trips by chance. max_examples is the suite's budget; a test sets its own only where it is about cost.
# "fuzz" (on demand): randomised, 20x the examples, failures kept in the local examples database
# (.hypothesis/, not committed) and printed with a reproduce blob; each one it finds becomes an @example:
#     PNS_DATA_ROOT=... .venv/bin/python -m pytest -q -p no:cacheprovider --hypothesis-profile=fuzz \
#         tests/test_fuzz_loaders.py tests/test_fuzz_real_files.py      (or PNS_HYPOTHESIS_PROFILE=fuzz)
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("pns", derandomize=True, database=None, deadline=None, max_examples=40,
                          print_blob=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, max_examples=800, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                 HealthCheck.data_too_large])
settings.load_profile(os.environ.get("PNS_HYPOTHESIS_PROFILE", "pns"))
# ---- end of the hypothesis profiles block -------------------------------------------------------------
