"""Skeleton topology: joint paths -> parent-index array, validated.

A skeleton is a parent-index array with parents before children (as
``UsdSkelTopology``): ``parents[j] < j`` for every joint, ``-1`` for roots.
Joint names are USD joint paths ("Root/Spine/Neck"); a joint's parent is the
path with its last
element removed ("Root/Spine" for "Root/Spine/Neck"). ``UsdSkelTopology``
makes a joint whose parent path is not a joint a root; we treat that as an
error and say which joint (it is almost always an authoring mistake), as we
do for duplicates and a parent listed after its child.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def parents_from_paths(joints) -> np.ndarray:
    """Parent index per joint from joint paths, as ``UsdSkelTopology`` does:
    the parent of "A/B/C" is the joint named "A/B" if present, else -1 (a root).
    Joint paths are taken as given (no normalisation). Returns (J,) int32.
    Duplicates are not detected here; see :func:`validate_joint_paths`."""
    index = {}
    for i, name in enumerate(joints):
        index.setdefault(str(name), i)
    parents = np.full(len(joints), -1, dtype=np.int32)
    for i, name in enumerate(joints):
        name = str(name)
        if "/" in name:
            parent = name.rsplit("/", 1)[0]
            parents[i] = index.get(parent, -1)
    return parents


def validate_joint_paths(joints) -> tuple[bool, str]:
    """Check joint path tokens: non-empty, no duplicates, and a parent path
    that names a joint must be a joint earlier in the list. Also a joint
    "A/B" whose parent "A" is missing is reported (UsdSkel would silently make
    it a root; we say so because it is almost always an authoring error).
    Returns (ok, reason)."""
    seen: dict[str, int] = {}
    for i, name in enumerate(joints):
        name = str(name)
        if not name or name.startswith("/") or name.endswith("/") or "//" in name:
            return False, f"joint {i} has an invalid path {name!r}"
        if name in seen:
            return False, f"joint {name!r} is listed twice (indices {seen[name]} and {i})"
        seen[name] = i
    for i, name in enumerate(joints):
        name = str(name)
        if "/" in name:
            parent = name.rsplit("/", 1)[0]
            if parent not in seen:
                return False, f"joint {name!r} (index {i}): its parent path {parent!r} is not a joint"
            if seen[parent] > i:
                return False, (f"joint {name!r} (index {i}) comes before its parent "
                               f"{parent!r} (index {seen[parent]}); parents must precede children")
    return True, ""


def validate_parents(parents) -> tuple[bool, str]:
    """Check a parent-index array: each ``parents[j]`` is -1 or in [0, J), no
    joint is its own ancestor (cycle), and parents precede children.
    Returns (ok, reason), like ``UsdSkelTopology::Validate``."""
    p = np.asarray(parents)
    n = len(p)
    for j in range(n):
        pj = int(p[j])
        if pj < -1 or pj >= n:
            return False, f"joint {j} has parent index {pj}, outside [-1, {n})"
        if pj == j:
            return False, f"joint {j} is its own parent (cycle)"
    for j in range(n):  # cycle check by walking up at most n steps
        k, steps = int(p[j]), 0
        while k >= 0:
            if k == j or steps > n:
                return False, f"joint {j} is its own ancestor (cycle)"
            k, steps = int(p[k]), steps + 1
    for j in range(n):
        if int(p[j]) > j:
            return False, f"joint {j} comes before its parent {int(p[j])}; parents must precede children"
    return True, ""


@dataclass(frozen=True)
class Topology:
    """A validated skeleton topology.

    parents: (J,) int32, ``parents[j] < j``, -1 for roots.
    levels: joints grouped by depth (tuple of int32 arrays), for level-by-level
    batched forward kinematics.
    """

    parents: np.ndarray

    def __init__(self, parents):
        p = np.asarray(parents, dtype=np.int32).reshape(-1)
        ok, reason = validate_parents(p)
        if not ok:
            raise ValueError(f"invalid skeleton topology: {reason}")
        p = p.copy()
        p.setflags(write=False)
        object.__setattr__(self, "parents", p)

    @classmethod
    def from_paths(cls, joints) -> "Topology":
        ok, reason = validate_joint_paths(joints)
        if not ok:
            raise ValueError(f"invalid skeleton topology: {reason}")
        return cls(parents_from_paths(joints))

    def __len__(self) -> int:
        return len(self.parents)

    @property
    def depth(self) -> np.ndarray:
        """(J,) int32 depth of each joint (roots 0)."""
        d = np.zeros(len(self.parents), dtype=np.int32)
        for j, pj in enumerate(self.parents):
            d[j] = 0 if pj < 0 else d[pj] + 1
        return d

    @property
    def levels(self) -> tuple[np.ndarray, ...]:
        d = self.depth
        return tuple(np.nonzero(d == k)[0].astype(np.int32) for k in range(int(d.max(initial=-1)) + 1))


def validate(parents) -> tuple[bool, str]:
    """Alias of :func:`validate_parents`."""
    return validate_parents(parents)


__all__ = ["Topology", "validate", "validate_parents", "validate_joint_paths", "parents_from_paths"]
