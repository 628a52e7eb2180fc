"""Warnings about a stage, each kind said once with a count of the prims like it."""

from __future__ import annotations

from collections import defaultdict


class Warnings:
    def __init__(self, path: str):
        self.path = path
        self.lines: list[str] = []
        self.seen: dict[str, list[str]] = defaultdict(list)

    def once(self, kind: str, prim: str, message: str) -> None:
        """Record a warning the first time ``kind`` occurs; count later ones."""
        self.seen[kind].append(prim)
        if len(self.seen[kind]) == 1:
            self.lines.append(f"{self.path}:{prim}: {message}")

    def finish(self) -> list[str]:
        out = list(self.lines)
        for kind, prims in self.seen.items():
            if len(prims) > 1:
                out.append(f"{self.path}: ({kind}: {len(prims) - 1} more prims like the above)")
        return out
