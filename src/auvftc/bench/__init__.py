"""auvftc.bench."""
