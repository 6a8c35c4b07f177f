"""``python -m biped_sim`` is the ``biped`` command."""

import sys

from biped_sim.cli import main

sys.exit(main())
