"""The one memory guard: every size a user chooses is estimated and refused before allocating.

Each entry that allocates in proportion to a number the user typed — an energy-map library's
grid (:meth:`t42_env.maps.EnergyMapLibrary.build`, ``t42 maps``, a sweep point), the number of
sub-envs of a vector env, a synthetic camera's blur kernel — estimates its peak in bytes and
calls :func:`check_memory`, which refuses (:class:`MemoryBudgetError`, a ``ValueError``: the
CLI prints it as one line) above :data:`REFUSE_FRACTION` of this machine's physical memory,
with the estimate in the message, and optionally announces large but allowed ones.
"""

from __future__ import annotations

import os
from collections.abc import Callable

REFUSE_FRACTION = 0.5
"""An allocation estimated above this fraction of physical memory is refused."""
ANNOUNCE_BYTES = 2 * 2**30
"""Above this estimate :func:`check_memory` calls its ``announce`` (if given)."""
GB = 2**30


class MemoryBudgetError(ValueError):
    """An allocation the machine cannot afford; ``need`` and ``have`` in bytes."""

    def __init__(self, message: str, need: int, have: int) -> None:
        super().__init__(message)
        self.need, self.have = need, have

    def __reduce__(self) -> tuple[type, tuple[str, int, int]]:  # picklable (Ray workers)
        return type(self), (str(self), self.need, self.have)


def physical_memory() -> int:
    """Physical memory of this machine, bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(need: float, what: str, *, advice: str = "",
                 announce: Callable[[str], None] | None = None) -> int:
    """Refuse ``what`` (the thing the user asked for, in their terms: "--grid-mm 0.1:
    building this library") when its estimated peak ``need`` (bytes) exceeds
    :data:`REFUSE_FRACTION` of physical memory: :class:`MemoryBudgetError` stating the
    estimate, the machine's memory and ``advice``. Above :data:`ANNOUNCE_BYTES` an allowed one
    is passed to ``announce``. Returns ``need`` as an int."""
    need = int(need)
    have = physical_memory()
    if need > REFUSE_FRACTION * have:
        raise MemoryBudgetError(
            f"{what} needs ≈ {need / GB:.1f} GB of memory, more than half of this machine's "
            f"{have / GB:.1f} GB" + (f"; {advice}" if advice else ""), need, have)
    if announce is not None and need > ANNOUNCE_BYTES:
        announce(f"{what} needs ≈ {need / GB:.1f} GB of memory")
    return need
