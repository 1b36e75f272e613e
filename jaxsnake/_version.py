"""The installed package's version: a leaf module, so that any module may import it
without importing the package's root."""

from __future__ import annotations

import importlib.metadata

try:
    __version__ = importlib.metadata.version("jaxsnake")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"
