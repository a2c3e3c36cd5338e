"""The recorder and everything that reads its logs, in five rooms: ``record`` (the
recorder node, ``python -m recorder``), ``logfile`` (the MCAP format and reading a run's
log), ``evaluate`` (the metric d(s), ``python -m recorder.evaluate``), ``view`` (Foxglove,
live and rendered) and ``replay`` (a log back onto the bus, ``python -m recorder.replay``).
``errors`` holds the package's one exception base."""
