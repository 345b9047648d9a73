"""Small helpers shared by the planning modules: the default domain and progress bars."""

from __future__ import annotations


def default_domain(domain, attributes):
    """``domain``, or the paper's lake when None; a TypeError naming the first
    missing attribute otherwise."""
    if domain is None:
        from ..envs.lake import LakeCrossing

        return LakeCrossing()
    for attribute in attributes:
        if not hasattr(domain, attribute):
            raise TypeError(f"domain must provide {attribute!r} (like LakeCrossing), got {type(domain).__name__}")
    return domain


def progress_bar(total, enabled, description, unit):
    """A tqdm bar, or a silent stand-in when ``enabled`` is false."""
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=description, unit=unit)


class _NoBar:
    def update(self, n=1):
        pass

    def set_postfix(self, **values):
        pass

    def close(self):
        pass
