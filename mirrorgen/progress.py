"""Progress bars: on a terminal only (CI logs stay clean), always on stderr."""
from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(iterable=None, *, desc: str, unit: str = "demo", total: int | None = None,
                 enabled: bool = True, **kwargs) -> tqdm:
    """A tqdm bar on stderr, shown only when ``enabled`` and stderr is a terminal."""
    return tqdm(iterable, desc=desc, unit=unit, total=total, file=sys.stderr, leave=False,
                disable=(None if enabled else True), dynamic_ncols=True, **kwargs)
