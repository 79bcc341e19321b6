"""Progress of long command-line runs (experiments over seeds, Monte-Carlo trials, LM
iterations of a solve): on stderr only, never into an output file.

- stderr is a terminal: a tqdm bar (count, rate, time left when the total is known) with the
  latest step's summary as its postfix;
- stderr is not a terminal (a log file, a pipe, CI): one line per step, which keeps logs
  readable where a redrawn bar would not be;
- quiet (``-q``): nothing.
"""

from __future__ import annotations

import sys
from typing import Literal, TextIO

from tqdm import tqdm


class Progress:
    """Steps of a run of `total` steps (None: unknown, e.g. LM iterations) on `stream`
    (default sys.stderr). Use as a context manager; `step(text)` after each step."""

    def __init__(self, total: int | None, desc: str, unit: str, quiet: bool = False,
                 stream: TextIO | None = None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        tty = not quiet and bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=True, dynamic_ncols=True,
                        ascii=False) if tty else None

    def step(self, text: str, n: int = 1) -> None:
        """One step done (`n` = 0: a state before the first step, e.g. the initial cost, shown
        at once); `text` is its one-line summary."""
        if self.quiet:
            return
        if self.bar is None:
            print(text, file=self.stream, flush=True)
        else:
            self.bar.set_postfix_str(text, refresh=n == 0)
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> Literal[False]:
        self.close()
        return False
