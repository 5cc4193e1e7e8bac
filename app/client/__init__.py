"""Overseer as the oversight layer of any agent: `OverseenEnv` wraps a Gymnasium env so that each
action passes a person (through a server) or an in-process overseer before it runs.

Importing it needs neither the web stack nor the database: the client speaks HTTP.
"""

from app.client.env import OverseenEnv

__all__ = ["OverseenEnv"]
