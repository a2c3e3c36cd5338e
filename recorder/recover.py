"""``python -m recorder.recover``: a killed recorder's log made whole. The command's entry only;
the code is ``recorder.record.recover``, in its room (docs/architecture.md)."""

import sys

from recorder.record.recover import main

if __name__ == "__main__":
    sys.exit(main())
