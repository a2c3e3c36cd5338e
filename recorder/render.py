"""``python -m recorder.render``: videos and stills of a log. The command's entry only;
the code is ``recorder.view.render``, in its room (docs/architecture.md)."""

import sys

from recorder.view.render import main

if __name__ == "__main__":
    sys.exit(main())
