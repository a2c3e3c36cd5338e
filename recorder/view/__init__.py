"""Viewing a run: the Foxglove viewing channels (``foxglove``: the scene, events and
metrics, fast and reference builders), the live Foxglove WebSocket server (``live``) and
videos and stills of a log (``render``: ``python -m recorder.render``)."""
