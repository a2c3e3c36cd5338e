"""Recording a run: the recorder node (``node``; ``python -m recorder`` starts it), its
pure core (``core``: what is logged, and when), the checks of each message (``checks``),
the lockstep step order (``steps``), continuing a stopped recorder's log (``resume``) and
making a killed recorder's log whole (``recover``: ``python -m recorder.recover``)."""
