"""auvftc.fmi."""
