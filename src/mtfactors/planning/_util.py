"""Progress bars for the planning modules (a silent stand-in when disabled)."""

from __future__ import annotations

from typing import Any


def progress_bar(total: int, enabled: bool, description: str, unit: str) -> Any:
    """A tqdm bar, or a silent stand-in when ``enabled`` is false."""
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=description, unit=unit)


class _NoBar:
    def update(self, n: float = 1) -> None:
        pass

    def set_postfix(self, **values: Any) -> None:
        pass

    def close(self) -> None:
        pass
