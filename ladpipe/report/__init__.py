"""ladpipe.report (being built)."""
