"""``python -m vla_biped`` is the ``biped`` command."""

import sys

from vla_biped.cli import main

sys.exit(main())
