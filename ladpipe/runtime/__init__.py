"""The wheelchair runtime: numpy only."""
