"""Progress bars (tqdm) shown on a terminal only.

Long loops wrap their iterable in :func:`progress`; when stderr is not a TTY
(pipes, CI, tests) nothing is printed.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def progress(
    iterable: Iterable[T], *, total: int | None = None, desc: str = "", enabled: bool | None = None
) -> Iterator[T]:
    """Iterate over ``iterable`` with a tqdm bar on a terminal.

    ``enabled=None`` shows the bar only when stderr is a TTY.
    """
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show:
        yield from iterable
        return
    from tqdm import tqdm

    yield from tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)
