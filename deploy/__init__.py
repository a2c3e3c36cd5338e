"""Launchers and deployment configurations."""
