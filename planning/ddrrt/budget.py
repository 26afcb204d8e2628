"""The SDR branch budget (source VI-1 B4/B5, V-2-3 and V-2-4).

B4: once in SDR mode the DDRRT may deploy at most

    branches = ⌊ total_samples × area(window cells) / free area of the layer ⌋

where the window is C_safe and the next cell of the sequence (“the next two cells”). Reaching
the budget means SDR failed (B5) and a reroute is requested (B6).

The source's worked examples are consistent with the floor: Figure 47–52 quotes “18.6 % of
2000 samples is 371” (a share of 18.55–18.60 % printed rounded: 0.186 × 2000 would be 372), and
Figure 46 quotes “17.75 percent of 1997 or 354 seeds” (354.47 floored). The second example
counts the samples still unused (1997 of 2000) as the base; `BudgetBase` selects which.

Improvement (source recommendation B2, optional): cap the budget by the number of safety discs
(π r²) that tile the window, so SDR does not keep sampling an area it has already covered.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np


class BudgetBase(enum.Enum):
    """Which sample count the area share applies to."""

    TOTAL = "total"  # Figures 47–52: 18.6 % of 2000
    REMAINING = "remaining"  # Figure 46: 17.75 % of the 1997 samples left


@dataclass(frozen=True)
class SdrBudget:
    """The computed SDR budget and the numbers it came from (for logs and the fig47 table)."""

    base_samples: int
    window_cells: tuple[int, ...]
    window_area_m2: float
    layer_free_area_m2: float
    share: float
    branches: int
    disc_cap: int | None = None

    def describe(self) -> str:
        cap = f", capped by {self.disc_cap} safety discs" if self.disc_cap is not None else ""
        return (f"SDR budget: {self.share * 100:.2f} % (cells {list(self.window_cells)}: "
                f"{self.window_area_m2:.0f} m² of {self.layer_free_area_m2:.0f} m²) of "
                f"{self.base_samples} samples = {self.branches} branches{cap}")


def sdr_branch_budget(total_samples: int, window_area_m2: float,
                      layer_free_area_m2: float) -> int:
    """⌊total_samples × window_area_m2 / layer_free_area_m2⌋ (B4), at least 1.

    >>> sdr_branch_budget(2000, 18.58, 100.0)
    371
    >>> sdr_branch_budget(1997, 17.75, 100.0)
    354
    """
    if total_samples < 0:
        raise ValueError(f"total_samples must be ≥ 0, got {total_samples}")
    if not layer_free_area_m2 > 0:
        raise ValueError(f"layer_free_area_m2 must be > 0, got {layer_free_area_m2}")
    if window_area_m2 < 0:
        raise ValueError(f"window_area_m2 must be ≥ 0, got {window_area_m2}")
    share = min(window_area_m2 / layer_free_area_m2, 1.0)
    # A tiny epsilon keeps exact products (e.g. 0.25 × 2000) from flooring to one less.
    return max(1, math.floor(total_samples * share + 1e-9))


def compute_sdr_budget(cell_area_m2: np.ndarray, window_cells: tuple[int, ...],
                       layer_free_area_m2: float, base_samples: int,
                       radius_m: float | None = None) -> SdrBudget:
    """Budget for the window `window_cells` (global indices into `cell_area_m2`).

    With `radius_m` the B2 disc cap ⌈window area / (π r²)⌉ is applied as well.
    """
    area = float(np.asarray(cell_area_m2, float)[list(window_cells)].sum())
    branches = sdr_branch_budget(base_samples, area, layer_free_area_m2)
    cap = None
    if radius_m is not None and radius_m > 0:
        cap = max(1, math.ceil(area / (math.pi * radius_m * radius_m)))
        branches = min(branches, cap)
    return SdrBudget(base_samples, tuple(int(c) for c in window_cells), area,
                     float(layer_free_area_m2), area / layer_free_area_m2, branches, cap)
