"""Progress of the long stages (decoding, pre-training, the stream, tuning trials): tqdm's bar
on a terminal; elsewhere (a log file, a pipe, CI) one line per stage when it ends, since a
bar redrawn with ``\\r`` writes hundreds of updates into a log."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any


def bar(iterable: Iterable[Any] | None = None, **options: Any) -> Any:
    """``tqdm(iterable, **options)`` where stderr is a terminal, else a :class:`StageLine`
    with the same options (``desc``, ``total``, ``initial``, ``disable``; the rest ignored)."""
    if sys.stderr.isatty():
        from tqdm.auto import tqdm

        return tqdm(iterable, **options)
    return StageLine(iterable, **options)


class StageLine:
    """The part of tqdm's surface the stages use (iterating, ``update``, ``n``,
    ``set_postfix``, ``refresh``, ``close``), writing one line on ``close``: what was done,
    in how long, with the last postfix (a pre-training's loss and accuracy)."""

    def __init__(
        self,
        iterable: Iterable[Any] | None = None,
        *,
        desc: str = "",
        total: int | None = None,
        initial: int = 0,
        disable: bool = False,
        **_: Any,
    ) -> None:
        self.iterable, self.desc, self.disable = iterable, desc, disable
        self.total = total if total is not None else _length(iterable)
        self.n, self.postfix, self.closed = initial, "", False
        self.start = time.monotonic()

    def __iter__(self) -> Iterator[Any]:
        for item in self.iterable or ():
            yield item
            self.n += 1
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, **values: Any) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def refresh(self) -> None:
        """Nothing to redraw: the line is written once, on :meth:`close`."""

    def close(self) -> None:
        if self.closed or self.disable:
            self.closed = True
            return
        self.closed = True
        done = f"{self.n}/{self.total}" if self.total is not None else str(self.n)
        extra = f" ({self.postfix})" if self.postfix else ""
        seconds = time.monotonic() - self.start
        print(f"{self.desc}: {done} in {seconds:.1f} s{extra}", file=sys.stderr, flush=True)


def _length(iterable: Any) -> int | None:
    try:
        return len(iterable)
    except TypeError:
        return None
