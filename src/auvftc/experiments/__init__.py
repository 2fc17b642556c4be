"""auvftc.experiments."""
