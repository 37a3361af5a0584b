"""Suite-wide settings: one intra-op thread per test process (the CI machine has 2 cores and small
tensors gain nothing from intra-op threads; parallel test processes would otherwise contend)."""

import os

import torch

torch.set_num_threads(int(os.environ.get("PNS_TEST_THREADS", "1")))
