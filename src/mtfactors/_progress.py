"""Progress bars of long calls (tqdm on stderr; a silent stand-in when disabled)."""

from __future__ import annotations

import sys
from typing import Any


def progress_bar(total: int, enabled: bool, description: str, unit: str, *, initial: int = 0) -> Any:
    """A tqdm bar on stderr of ``total`` steps (``initial`` of them done), or a silent stand-in when
    ``enabled`` is false (with the same ``update``, ``set_postfix`` and ``close``)."""
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=description, unit=unit, file=sys.stderr, dynamic_ncols=True)


class _NoBar:
    def update(self, n: float = 1) -> None:
        pass

    def set_postfix(self, **values: Any) -> None:
        pass

    def close(self) -> None:
        pass
