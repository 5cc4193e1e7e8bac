"""Infrastructure the rest of the app stands on: the database, change signals, leases, templates."""
