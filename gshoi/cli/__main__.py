"""``python -m gshoi.cli ...`` (e.g. under torchrun for DDP training) runs the ``gshoi`` command."""

import sys

from gshoi.cli.main import main

sys.exit(main())
