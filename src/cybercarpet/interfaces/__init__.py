"""User interfaces of the package: the ``cybercarpet`` command line (:mod:`.cli`) and its
progress reporting on stderr (:mod:`.progress`)."""

from cybercarpet.interfaces.cli import main

__all__ = ["main"]
