"""``python -m pns_plugin ...`` is the ``pns`` command."""

import sys

from .cli import main

sys.exit(main())
