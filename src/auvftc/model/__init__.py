"""auvftc.model."""
