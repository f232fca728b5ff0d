"""Scenes in, files out: scene files and validation, schedules, atomic output, plots, export."""
