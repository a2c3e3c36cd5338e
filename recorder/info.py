"""``python -m recorder.info LOG``: what a log holds (channels, counts, steps, the run's
configuration, its outcome). The command's entry only; the code is
``recorder.logfile.info``, in its room (docs/architecture.md)."""

import sys

from recorder.logfile.info import main

if __name__ == "__main__":
    sys.exit(main())
