"""python -m recorder.replay LOG.mcap: the command line of recorder.replay.play.

Nothing imports this module: the command's code is loaded once, as recorder.replay.play.
"""

from bus.stopflag import StopFlag

StopFlag.install()  # first: a Ctrl-C during the imports below is a clean stop

import sys  # noqa: E402

from recorder.replay.play import main  # noqa: E402

sys.exit(main())
