"""jaxal's version, importable from any layer without loading the package's lazy API (results.json records it)."""

__version__ = "0.1.0"
