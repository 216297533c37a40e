"""The command line (click)."""

from clmatcap.cli.main import main

__all__ = ["main"]
