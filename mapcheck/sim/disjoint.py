"""Disjoint sets (union-find with path halving) for grouping map lines and approaches."""

from __future__ import annotations


class DisjointSets:
    """``n`` items in singleton sets; ``join`` merges two sets, ``groups`` lists them."""

    def __init__(self, n: int) -> None:
        self._parent = list(range(n))

    def root(self, i: int) -> int:
        """The representative of ``i``'s set."""
        parent = self._parent
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(self, keep: int, other: int) -> None:
        """Merge ``other``'s set into ``keep``'s (``keep``'s representative stays)."""
        self._parent[self.root(other)] = self.root(keep)

    def groups(self) -> list[list[int]]:
        """Every set as its ascending items, the sets ordered by representative."""
        out: dict[int, list[int]] = {}
        for i in range(len(self._parent)):
            out.setdefault(self.root(i), []).append(i)
        return [out[k] for k in sorted(out)]
