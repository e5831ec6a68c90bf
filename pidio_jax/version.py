"""The package version (part of every data cache's key: a new version rebuilds the caches)."""

__version__ = "0.1.0"
