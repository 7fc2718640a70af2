"""ladpipe.sync (being built)."""
