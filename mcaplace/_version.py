"""The version, declared once: the package's metadata (pyproject.toml reads it from here), the outputs'
`mcaplace_version` and the batch's content hashes. Its own module, so that the code below the top level
reads it without importing the package's API."""

__version__ = "0.5.0"
