"""Progress bars: on a terminal only (CI logs stay clean), always on stderr."""
from __future__ import annotations

import sys


def progress_bar(iterable=None, *, desc: str, unit: str = "demo", total: int | None = None,
                 enabled: bool = True, **kwargs):
    """A tqdm bar on stderr, shown only when ``enabled`` and stderr is a terminal. Over an
    ``iterable`` that shows no bar, the iterable itself (tqdm is not even imported: start-up);
    without one, a bar object to ``update`` (disabled when it would not show)."""
    shown = enabled and sys.stderr.isatty()
    if iterable is not None and not shown:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, unit=unit, total=total, file=sys.stderr, leave=False,
                disable=not shown, dynamic_ncols=True, **kwargs)
