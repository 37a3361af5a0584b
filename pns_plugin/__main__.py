"""``python -m pns_plugin ...`` is the ``pns`` command."""

import sys

from pns_plugin.apps.cli import main

sys.exit(main())
