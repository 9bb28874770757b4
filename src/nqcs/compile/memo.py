"""``Memo``: a dict that forgets everything once it holds ``limit`` entries (the per-process memories of
:mod:`nqcs.compile`: probed outputs, checked twins, tried pieces), so that a long session of many models keeps
a bounded memory and a forgotten entry is only computed again."""
from __future__ import annotations

__all__ = ["Memo"]


class Memo(dict):
    """A dict of at most ``limit`` entries: storing one more first clears it. ``add(key)`` stores ``True``
    (a set's use)."""

    def __init__(self, limit: int = 256):
        super().__init__()
        self.limit = int(limit)

    def __setitem__(self, key, value):
        if key not in self and len(self) >= self.limit:
            self.clear()
        super().__setitem__(key, value)

    def add(self, key) -> None:
        self[key] = True
