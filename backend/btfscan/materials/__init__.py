"""The virtual camera's physics: simulated flat material samples rendered for a light and a view direction.

`Material(name, size, seed).render(light, view)` gives linear HDR float32 RGB, deterministic per arguments.
A name is one of the four named materials (`material_names()`) or `random:SEED`, a draw of the family.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from btfscan.geometry import Direction
from btfscan.imaging import Image
from btfscan.materials import family
from btfscan.materials.library import MATERIALS
from btfscan.materials.shading import Surface, prepared, render

__all__ = ["MATERIALS", "Material", "check_material", "material_names"]


def material_names() -> list[str]:
    """The named materials (besides them, every `random:SEED` is a material)."""
    return sorted(MATERIALS)


def check_material(name: str) -> str:
    """`name` if it names a material, else ValueError saying what is accepted."""
    if name in MATERIALS or family.family_seed(name) is not None:
        return name
    raise ValueError(f"unknown material {name!r}; known: {', '.join(material_names())}, or random:SEED")


@dataclass
class Material:
    """A simulated material sample; its maps are built once, on the first render."""

    name: str
    size: int | tuple[int, int] = 512
    seed: int = 0
    _surface: Surface | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        check_material(self.name)
        h, w = (self.size, self.size) if isinstance(self.size, int) else self.size
        if h < 8 or w < 8:
            raise ValueError(f"image size must be at least 8x8, got {h}x{w}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.size, self.size) if isinstance(self.size, int) else (self.size[0], self.size[1])

    @property
    def surface(self) -> Surface:
        if self._surface is None:
            rng = np.random.default_rng([self.seed, *self.name.encode()])
            drawn = family.family_seed(self.name)
            if drawn is None:
                self._surface = prepared(MATERIALS[self.name](rng, self.shape))
            else:
                self._surface = prepared(family.build(family.recipe(drawn), rng, self.shape))
        return self._surface

    def render(self, light: Direction, view: Direction) -> Image:
        """Radiance image (h, w, 3) for a unit-irradiance distant light and a distant view."""
        return render(self.surface, light.vector(), view.vector())
