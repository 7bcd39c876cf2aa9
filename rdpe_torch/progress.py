"""An optional progress bar (tqdm, from the ``viz`` extra), shared by the runner and the recorder."""

from __future__ import annotations

from typing import Any


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, text: str) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, enabled: bool, unit: str = "step", **kw: Any):
    """A tqdm bar when ``enabled`` and tqdm is installed, else an object that does nothing."""
    if enabled:
        try:
            from tqdm.auto import tqdm  # noqa: PLC0415 (optional: the viz extra)
        except ImportError:
            return _NoBar()
        return tqdm(total=total, unit=unit, **kw)
    return _NoBar()
