"""MAC grid geometry: cell counts, spacing, face shapes, domain sides.

Pressure, flags and the level set live at cell centres, shape (nx, ny, nz);
u on x-faces (nx+1, ny, nz), v on y-faces, w on z-faces. Gravity is along -y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

AIR, FLUID, SOLID = 0, 1, 2
SIDES = ("x-", "x+", "y-", "y+", "z-", "z+")


@dataclass(frozen=True)
class Grid:
    size: tuple[float, float, float]  # metres
    resolution: int  # cells along the longest axis
    open_sides: tuple[str, ...] = field(default=())

    @property
    def dx(self) -> float:
        return max(self.size) / self.resolution

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(max(1, int(round(s / self.dx))) for s in self.size)

    @property
    def extent(self) -> np.ndarray:
        """The simulated box in metres (cell counts times dx; may differ from size by rounding)."""
        return np.array(self.shape, dtype=np.float64) * self.dx

    def face_shape(self, axis: int) -> tuple[int, int, int]:
        s = list(self.shape)
        s[axis] += 1
        return tuple(s)

    @property
    def open_mask(self) -> np.ndarray:
        """uint8[6]: 1 where a side (x-, x+, y-, y+, z-, z+) is open to air."""
        return np.array([1 if s in self.open_sides else 0 for s in SIDES], dtype=np.uint8)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, ny, nz = self.shape
        dx = self.dx
        return ((np.arange(nx) + 0.5) * dx, (np.arange(ny) + 0.5) * dx, (np.arange(nz) + 0.5) * dx)
