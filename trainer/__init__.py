"""Overseer's RL library: environments, models, planning, oversight and the training schedule.

This package knows nothing of the web app or the database (`app/` imports it, never the reverse).
"""
