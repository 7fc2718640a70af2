"""``python -m ladpipe``: the same command line as the ``ladpipe`` console script (one-line errors included)."""

from ladpipe.console import main

main()
