"""python -m recorder.evaluate LOG.mcap ...: the command line of recorder.evaluate.cli."""

import sys

from recorder.evaluate.cli import main

sys.exit(main())
