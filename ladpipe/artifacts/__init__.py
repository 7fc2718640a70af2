"""ladpipe.artifacts (being built)."""
