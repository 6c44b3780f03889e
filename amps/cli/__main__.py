"""`python -m amps.cli`: the `amps` command line (what docker-compose and a restart run)."""

import sys

from amps.cli import main

sys.exit(main())
