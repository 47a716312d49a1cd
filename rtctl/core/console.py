"""One live line on a console: rewritten in place on a TTY, one line per
update when the stream is a file or a pipe (logs keep every update)."""

from __future__ import annotations

import sys


class LiveLine:
    """`show(text)` replaces the line on a TTY, appends a line elsewhere;
    `end()` leaves the cursor on a fresh line once anything was shown."""

    def __init__(self, stream=None) -> None:
        self.s = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.s, "isatty", None) and self.s.isatty())
        self.printed = False

    def show(self, text: str) -> None:
        self.s.write(("\r" + text + "\x1b[K") if self.tty else text + "\n")
        self.s.flush()
        self.printed = True

    def end(self) -> None:
        if self.printed and self.tty:
            self.s.write("\n")
            self.s.flush()
        self.printed = False
