"""A run's log: the MCAP format, written (``mcap_writer``) and read (``mcap_reader``),
each fast beside mcap's own reference; reading a run's log (``log``: ``read_log``,
``LogReader``, ``LogWriter``) and what a log holds (``info``:
``python -m recorder.info``)."""
