"""ladpipe.learn (being built)."""
