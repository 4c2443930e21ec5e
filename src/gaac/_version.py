"""The package version, in one place (the package, its run folders and pyproject agree)."""

__version__ = "0.1.0"
