"""The commands: thin callers that parse arguments, call the library and print."""

from clfusion.cli.main import main

__all__ = ["main"]
