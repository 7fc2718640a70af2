"""ladpipe.ingest (being built)."""
