"""Suite-wide settings: one intra-op thread per test process (the CI machine has 2 cores and small
tensors gain nothing from intra-op threads; parallel test processes would otherwise contend)."""

import os

import torch

torch.set_num_threads(int(os.environ.get("PNS_TEST_THREADS", "1")))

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
