"""MCAP run logs: writing, reading, replay, and the Fréchet evaluator."""
