"""Example controller plug-ins from the cyclic-pursuit literature (docs/controllers.md)."""
