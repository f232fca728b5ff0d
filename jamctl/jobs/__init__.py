"""Whole jobs behind the CLI commands: a scene in, result objects and files out."""
