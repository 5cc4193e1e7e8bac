"""Overseer's web app: people approve or block proposed actions, then the blocker takes over."""
