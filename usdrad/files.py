"""Files a bake reads and writes: content hashes (the output's atomic replacement is in
:mod:`usdrad.usd.write`)."""

from __future__ import annotations

import hashlib


def file_hash(path: str) -> str:
    """SHA-256 of a file's bytes, hex."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
