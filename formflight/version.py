"""The package version, kept apart so that any layer can stamp it on its outputs."""

__version__ = "0.1.0"
