"""ladpipe.sim (being built)."""
