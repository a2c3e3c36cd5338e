"""Zenoh sessions, key expressions, message records and link emulation."""
