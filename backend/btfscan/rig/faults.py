"""Random faults for the simulators: a share of their exchanges goes wrong, in one of a few ways, at random.

Contract: `pick()` is called once per exchange and says which fault (if any) to inject; draws are seeded, so a
run's sequence of choices repeats, and each injected fault is counted in `injected`.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field


@dataclass
class RandomFaults:
    kinds: tuple[str, ...]
    rate: float = 0.0  # share of exchanges that go wrong, each kind equally likely
    seed: int = 0
    injected: dict[str, int] = field(init=False)
    rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"a fault rate is a share between 0 and 1, got {self.rate}")
        self.rng = random.Random(self.seed)
        self.injected = dict.fromkeys(self.kinds, 0)

    def pick(self) -> str | None:
        if self.rate <= 0 or self.rng.random() >= self.rate:
            return None
        kind = self.rng.choice(self.kinds)
        self.injected[kind] += 1
        return kind
