"""The live run page under one name: the snapshot of a run, its fan-out to every open stream, the
charts, the frames and the comparison page."""
