"""Spatial Dispersion Reduction: the tree scheduling of the source's Appendix A.

Appendix A, restated (one iteration = one seed):

    New_tree_growth = false; select the initial cell (C_safe)
    for N iterations:
        draw a seed s
        if New_tree_growth:
            map s into TC_next → x2; x1 = nearest of x2 in the active tree T
            try to connect x1 → x2
            if no collision (and x2 lies in TC_next):
                new tree T_new rooted at x2, first extension toward x1; T_new becomes the
                active tree; TC_current = TC_next
            else:
                map s into TC_current → x2; nearest x1 in T; try to connect
        else:
            map s into TC_current → x2; nearest x1 in T; try to connect
        New_tree_growth = (I_seq < I_seq_max)      # index of TC_current in the sequence
        stop when the current sample reached the goal

`SdrSchedule` holds only this bookkeeping (cell window, index, the scheduling flag, the budget
used); the planner does the geometry. A schedule *succeeds* once TC_current is the last cell of
the window (the tree breached into the next cell) and *fails* when the budget is spent (B5),
or — ours, session 3 — when the planner has shown the window cut between the tree and its
last cell (`declare_cut`, the cut probe of docs/ddrrt.md item 17).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace


class SdrOutcome(enum.Enum):
    """Where an SDR episode stands."""

    RUNNING = "running"
    BREACHED = "breached"  # a tree is rooted in the window's last cell
    FAILED = "failed"  # budget reached (B5): request a reroute (B6)


class SdrAction(enum.Enum):
    """What the current iteration must do first (Appendix A's branch)."""

    TRY_NEXT_CELL = "try_next_cell"  # a new tree is scheduled: sample in TC_next
    GROW_CURRENT = "grow_current"  # sample in TC_current


@dataclass(frozen=True)
class SdrSchedule:
    """Appendix A's scheduling state over a window of cells (global indices).

    `window[0]` is C_safe; `i_seq` indexes TC_current; `I_seq,max` = len(window) − 1.
    """

    window: tuple[int, ...]
    budget: int
    i_seq: int = 0
    new_tree_growth: bool = False  # Appendix A initialises it false
    used: int = 0
    trees_rooted: int = 0
    cut: bool = False  # ours: the window is shown cut (no breach possible), SDR failed

    def __post_init__(self) -> None:
        if len(self.window) < 1:
            raise ValueError("an SDR window needs at least one cell")
        if self.budget < 1:
            raise ValueError(f"SDR budget must be ≥ 1, got {self.budget}")

    @property
    def i_seq_max(self) -> int:
        return len(self.window) - 1

    @property
    def current_cell(self) -> int:
        return self.window[self.i_seq]

    @property
    def next_cell(self) -> int | None:
        return self.window[self.i_seq + 1] if self.i_seq < self.i_seq_max else None

    @property
    def action(self) -> SdrAction:
        if self.new_tree_growth and self.next_cell is not None:
            return SdrAction.TRY_NEXT_CELL
        return SdrAction.GROW_CURRENT

    @property
    def outcome(self) -> SdrOutcome:
        if self.i_seq >= self.i_seq_max and self.trees_rooted > 0:
            return SdrOutcome.BREACHED
        if self.cut or self.used >= self.budget:
            return SdrOutcome.FAILED
        return SdrOutcome.RUNNING

    def after_iteration(self, rooted_new_tree: bool) -> SdrSchedule:
        """Close one iteration. `rooted_new_tree`: the TC_next connection succeeded and a new
        tree was rooted there (only possible when the action was TRY_NEXT_CELL)."""
        if rooted_new_tree and self.action is not SdrAction.TRY_NEXT_CELL:
            raise ValueError("a new tree can be rooted only when one was scheduled")
        i_seq = self.i_seq + 1 if rooted_new_tree else self.i_seq
        return replace(self, i_seq=i_seq, used=self.used + 1,
                       trees_rooted=self.trees_rooted + int(rooted_new_tree),
                       new_tree_growth=i_seq < self.i_seq_max)

    def declare_cut(self) -> SdrSchedule:
        """The window is cut between the active tree and its last cell: SDR has failed with
        `used` seeds of the budget spent (ours; the source only fails on the budget)."""
        return replace(self, cut=True)
