"""``python -m cybercarpet``: the same command line as the ``cybercarpet`` script."""

from cybercarpet.interfaces.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
