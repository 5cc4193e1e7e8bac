"""The background worker (the loop that claims runs and drives the trainer) and the scripted
person that answers a run over HTTP (`overseer replay`)."""
