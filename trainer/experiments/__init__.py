"""The paper's experiments over many runs: the reproduction (`reproduce`), the blocker study
(`blocker_study`), the process pool they share (`pool`), reading a reproduction directory back
(`runs`), the statistics (`stats`), the Markdown (`report`) and the figures (`figures`)."""
