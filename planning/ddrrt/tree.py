"""The DDRRT's forest: nodes of several trees in one set of growable arrays.

Appendix A roots a new tree in the next cell whose first extension goes back to the old tree;
we store that link as the new root's parent, so a path from any node back to the aircraft is
the parent chain whatever tree it crosses. Each edge is an arc (`curvature_per_m`,
`length_m`) leaving its parent with the parent's heading (see `steering`); altitude varies
linearly along an edge (only layer-change edges climb).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planning.ddrrt.steering import arc_points

# columns of Forest.pose
X, Y, ALT, PSI, T = range(5)


class Forest:
    """Growable node storage (internal to one planning call; not shared)."""

    def __init__(self, capacity: int = 1024) -> None:
        self.pose = np.empty((capacity, 5))
        self.parent = np.empty(capacity, dtype=np.int64)
        self.tree = np.empty(capacity, dtype=np.int32)
        self.kappa = np.empty(capacity)
        self.length = np.empty(capacity)
        self.tail = np.empty(capacity)  # straight leg after the arc (m; `Extension.tail_m`)
        self.n = 0
        self.n_trees = 0
        self.tree_roots: list[int] = []
        # every tree is the contiguous range from its root to the next root while only the
        # newest tree grows (Appendix A); an older tree made active again breaks that
        self.contiguous = True

    def _grow(self) -> None:
        cap = 2 * self.pose.shape[0]
        for name in ("pose", "parent", "tree", "kappa", "length", "tail"):
            old = getattr(self, name)
            new = np.empty((cap, *old.shape[1:]), dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def add(self, pose: tuple[float, float, float, float, float], parent: int,
            kappa: float, length: float, new_tree: bool = False, tail: float = 0.0) -> int:
        if self.n == self.pose.shape[0]:
            self._grow()
        i = self.n
        self.pose[i] = pose
        self.parent[i] = parent
        self.kappa[i] = kappa
        self.length[i] = length
        self.tail[i] = tail
        if new_tree or self.n_trees == 0:
            self.tree[i] = self.n_trees
            self.tree_roots.append(i)
            self.n_trees += 1
        else:
            self.tree[i] = self.tree[parent]
            if self.tree[i] != self.n_trees - 1:
                self.contiguous = False
        self.n += 1
        return i

    def promote_last_to_root(self) -> None:
        """Make the newest node the root of a new tree (its parent link is kept, so branches
        still lead back to the aircraft); the trees stay contiguous ranges."""
        if self.n == 0:
            raise ValueError("an empty forest has no node to promote")
        i = self.n - 1
        if self.tree_roots and self.tree_roots[-1] == i:
            return
        self.tree[i] = self.n_trees
        self.tree_roots.append(i)
        self.n_trees += 1

    def nearest(self, tx: float, ty: float, tree: int | None, heading_weight_m: float) -> int:
        """Node minimising distance + heading_weight_m·|heading error| to the target, over
        one tree (or all when `tree` is None).

        Appendix A grows only the newest tree, so a tree's nodes are usually the contiguous
        range from its root to the next tree's root (`members`)."""
        ids = self.members(tree)
        p = self.pose[ids]
        dx, dy = tx - p[:, X], ty - p[:, Y]
        cost = np.hypot(dx, dy)
        if heading_weight_m > 0:
            err = np.abs((np.arctan2(dy, dx) - p[:, PSI] + math.pi) % (2 * math.pi) - math.pi)
            cost += heading_weight_m * err
        best = int(np.argmin(cost))
        return int(ids[best]) if isinstance(ids, np.ndarray) else ids.start + best

    def members(self, tree: int | None) -> slice | np.ndarray:
        """The node indices of one tree (all nodes when None): a slice while every tree is
        a contiguous range, else an index array."""
        if tree is None:
            return slice(0, self.n)
        if self.contiguous:
            return slice(self.tree_roots[tree],
                         self.tree_roots[tree + 1] if tree + 1 < self.n_trees else self.n)
        return np.flatnonzero(self.tree[: self.n] == tree)

    def branch(self, node: int) -> np.ndarray:
        """Node indices from the first root to `node`."""
        out = []
        while node >= 0:
            out.append(node)
            node = int(self.parent[node])
        return np.asarray(out[::-1], dtype=np.int64)


@dataclass(frozen=True)
class Continuation:
    """A path through the forest: node poses (N, 5) x_m, y_m, alt_amsl_m, heading_rad, t_s,
    and the arcs between them (curvature_per_m, length_m of edge i → i+1)."""

    poses: np.ndarray
    curvature_per_m: np.ndarray
    length_per_edge_m: np.ndarray

    @classmethod
    def from_forest(cls, forest: Forest, node: int) -> Continuation:
        """The branch from the first root to `node`; a turn-then-straight edge (a tail) is
        two arcs here, with the pose where the turn ends between them (no tree node)."""
        ids = forest.branch(node)
        poses = forest.pose[ids].copy()
        kappa, length = forest.kappa[ids[1:]].copy(), forest.length[ids[1:]].copy()
        tail = forest.tail[ids[1:]]
        if not (tail > 0.0).any():
            return cls(poses, kappa, length)
        out_p, out_k, out_l = [poses[:1]], [], []
        for i in range(kappa.size):
            if tail[i] > 0.0:
                x, y, z, psi, t = poses[i]
                arc = float(length[i] - tail[i])
                frac = arc / float(length[i])
                ax, ay, ah = arc_points(x, y, psi, float(kappa[i]), np.array([arc]))[0]
                via = (ax, ay, z + frac * (poses[i + 1, ALT] - z), ah,
                       t + frac * (poses[i + 1, T] - t))
                out_p.append(np.array([via]))
                out_k += [float(kappa[i]), 0.0]
                out_l += [arc, float(tail[i])]
            else:
                out_k.append(float(kappa[i]))
                out_l.append(float(length[i]))
            out_p.append(poses[i + 1: i + 2])
        return cls(np.concatenate(out_p), np.array(out_k), np.array(out_l))

    @property
    def length_m(self) -> float:
        return float(self.length_per_edge_m.sum())

    @property
    def max_curvature_per_m(self) -> float:
        return float(np.abs(self.curvature_per_m).max()) if self.curvature_per_m.size else 0.0

    @property
    def end(self) -> np.ndarray:
        return self.poses[-1]

    def sample(self, spacing_m: float = 5.0) -> np.ndarray:
        """(M, 5) poses along the arcs every ≤ spacing_m (ends included)."""
        if spacing_m <= 0:
            raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
        out = [self.poses[:1]]
        for i in range(self.curvature_per_m.size):
            x, y, z, psi, t = self.poses[i]
            z1, t1 = self.poses[i + 1, ALT], self.poses[i + 1, T]
            length = float(self.length_per_edge_m[i])
            n = max(1, math.ceil(length / spacing_m))
            s = np.linspace(0.0, length, n + 1)[1:]
            kappa = float(self.curvature_per_m[i])
            if kappa == 0.0:
                psi = float(self.poses[i + 1, PSI])  # straight: along the edge's own heading
            pts = arc_points(x, y, psi, kappa, s)
            frac = s / length if length > 0 else np.ones_like(s)
            out.append(np.column_stack([pts[:, 0], pts[:, 1], z + frac * (z1 - z),
                                        pts[:, 2], t + frac * (t1 - t)]))
        return np.concatenate(out)

    def concat(self, other: Continuation) -> Continuation:
        """This path followed by `other` (whose first pose is this one's end)."""
        return Continuation(np.concatenate([self.poses, other.poses[1:]]),
                            np.concatenate([self.curvature_per_m, other.curvature_per_m]),
                            np.concatenate([self.length_per_edge_m, other.length_per_edge_m]))
