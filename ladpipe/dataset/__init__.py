"""ladpipe.dataset (being built)."""
