"""In-memory adapters for tests: a PX4-like vehicle and a fix source."""
