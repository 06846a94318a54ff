"""``python -m sim.cli ARGS`` runs the ``dexelmill`` command line."""
import sys

from sim.cli import main

sys.exit(main())
