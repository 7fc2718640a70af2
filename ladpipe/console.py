"""The ``ladpipe`` console script: ``ladpipe ingest`` starts hashing its input logs before the CLI loads.

An ingest records each log's SHA-256 (its provenance), and hashing a log takes the time of reading it once,
while the typer app and the pydantic models it builds its parameters with load on one core as the other
waits; so the logs named on the command line are hashed from the first moment, on a daemon thread
(:func:`ladpipe.ingest.digest.hash_ahead`), and the ingest takes those hashes when it comes to them. The
command line is only guessed at here: typer still parses it, and a wrong guess costs a wasted hash, never a
wrong one.
"""

from __future__ import annotations

import sys

__all__ = ["INGEST_VALUE_OPTIONS", "main", "named_inputs"]

#: Options of `ladpipe ingest` that take a value (every other option is a flag).
INGEST_VALUE_OPTIONS = frozenset({"--out", "--msg-dir", "--protocol", "--topics", "--start", "--end"})


def named_inputs(args: list[str]) -> list[str]:
    """The positional arguments of an ``ingest`` command line (``args`` after the command name)."""
    names: list[str] = []
    skip = False
    for i, arg in enumerate(args):
        if skip:
            skip = False
        elif arg == "--":
            names.extend(args[i + 1 :])
            break
        elif arg.startswith("-"):
            skip = arg in INGEST_VALUE_OPTIONS
        else:
            names.append(arg)
    return names


def main() -> None:
    """Run the CLI (:func:`ladpipe.cli.main`), hashing an ingest's logs from the start."""
    args = sys.argv[1:]
    if args[:1] == ["ingest"] and "--help" not in args:
        from ladpipe.ingest.digest import hash_ahead

        hash_ahead(named_inputs(args[1:]))
    from ladpipe.cli import main as cli_main

    cli_main()
