"""The package version (read by ``pyproject.toml`` and recorded in every bake layer)."""

VERSION = "0.1.0"
