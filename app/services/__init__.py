"""What the routes do to the database, by resource (runs, decisions, accounts); shared by the JSON
API and the pages."""
