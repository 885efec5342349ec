"""Progress on the console, drawn with rich: every command's long work and live's status.

On a terminal a phase of work is a bar with its percentage and ETA on stderr (stdout keeps
the tables), and live's status is one panel rewritten in place on stdout. Elsewhere (a pipe,
a file) no escape code is written: a phase says nothing for its first PLAIN_AFTER_S (so a
short run's output is what it always was), then one plain line per PLAIN_STEP of its work,
or after PLAIN_EVERY_S without one; live prints its plain status line.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console, RenderableType
from rich.live import Live
from rich.progress import (
    BarColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

PLAIN_AFTER_S = 5.0
"""A phase prints no plain line before it has run this long (s)."""
AFTER_ENV = "REDIMU_GCS_PROGRESS_AFTER_S"
"""The environment variable that sets PLAIN_AFTER_S (0: plain lines from the start)."""
PLAIN_STEP = 0.1
"""A plain line each time this share more of the phase is done."""
PLAIN_EVERY_S = 30.0
"""...or when this long (s) has passed without one (a quiet stretch, a phase with no total)."""
BAR_EVERY_S = 0.1
"""The bar takes a new count at most this often (s): a loop may report every step."""


def is_terminal(stream) -> bool:
    """Whether `stream` is a terminal that takes cursor moves (rich's own test)."""
    console = Console(file=stream)
    return console.is_terminal and not console.is_dumb_terminal


def _plain_after_s() -> float:
    try:
        return max(0.0, float(os.environ.get(AFTER_ENV, PLAIN_AFTER_S)))
    except ValueError:
        return PLAIN_AFTER_S


def _bar(console: Console) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                    TextColumn("{task.fields[count]}"), TimeElapsedColumn(),
                    TextColumn("ETA"), TimeRemainingColumn(),
                    TextColumn("{task.fields[detail]}"),
                    console=console, redirect_stdout=is_terminal(sys.stdout),
                    refresh_per_second=5)


class Phase:
    """One phase of work being shown (see `phase`); its loop calls `update`. Off a
    terminal a thread of its own says how long it has run when the loop is quiet."""

    def __init__(self, what: str, total: float | None, unit: str, bar: Progress | None,
                 say: Callable[[str], None]):
        self.what, self.total, self.unit = what, total, unit
        self.done = 0.0
        self.detail = ""
        self._bar, self._say = bar, say
        self._task = None if bar is None else bar.add_task(what, total=total, count="",
                                                           detail="")
        self._after_s = _plain_after_s()
        self._passes = 1
        self._start_s = self._shown_s = time.monotonic()
        self._rate_from: tuple[float, float] | None = None  # (time, done) of a pass's start
        self._line_s: float | None = None  # when the last plain line was printed
        self._line_share: float | None = None  # the share it gave
        self._next_share = PLAIN_STEP
        self._lock = threading.Lock()
        self._closed = threading.Event()
        if bar is None:
            threading.Thread(target=self._tick, name="progress", daemon=True).start()

    def update(self, done: float, total: float | None = None, detail: str | None = None):
        """`done` of `total` units so far (total: as before). A count lower than the last
        one starts a new pass over the work (a bar of its own)."""
        now = time.monotonic()
        with self._lock:
            if done < self.done:
                self._new_pass(now)
            if self._rate_from is None and done > 0:  # the pace from the first step on
                self._rate_from = (now, done)
            self.done = done
            self.total = self.total if total is None else total
            self.detail = self.detail if detail is None else detail
            if now - self._shown_s >= BAR_EVERY_S or done == self.total:
                self._shown_s = now
                self._show(now)

    def _new_pass(self, now: float) -> None:
        self._passes += 1
        self._rate_from, self._next_share = None, PLAIN_STEP
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done)
            self._bar.stop_task(self._task)
            self._task = self._bar.add_task(self.label, total=self.total, count="",
                                            detail="")

    @property
    def label(self) -> str:
        return self.what if self._passes == 1 else f"{self.what} (pass {self._passes})"

    def _count(self) -> str:
        if self.total is None:
            return f"{self.done:.0f} {self.unit}".strip() if self.done else ""
        return f"{self.done:.0f}/{self.total:.0f} {self.unit}".strip()

    def _tick(self) -> None:
        while not self._closed.wait(1.0):
            with self._lock:
                self._show(time.monotonic())

    def _show(self, now: float) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, total=self.total,
                             count=self._count(), detail=self.detail)
            return
        if now - self._start_s < self._after_s:
            return
        share = None if not self.total else min(1.0, self.done / self.total)
        quiet_s = now - (self._start_s if self._line_s is None else self._line_s)
        if share is not None and share >= self._next_share:
            self._next_share = (math.floor(share / PLAIN_STEP + 1e-9) + 1) * PLAIN_STEP
        elif quiet_s < PLAIN_EVERY_S:
            return
        self._line(now, share)

    def _line(self, now: float, share: float | None) -> None:
        text = f"{self.label}: "
        if share is None:
            text += ", ".join(filter(None, [self._count(), f"{now - self._start_s:.0f} s so far"]))
        else:
            text += f"{100 * share:.0f}% ({self._count()}), {now - self._start_s:.0f} s so far"
            left_s = self._left_s(now)
            if share < 1 and left_s is not None:
                text += f", about {left_s:.0f} s left"
        self._say(text + (f"; {self.detail}" if self.detail else ""))
        self._line_s, self._line_share = now, share

    def _left_s(self, now: float) -> float | None:
        """The time left at the pace of this pass so far, or None before it has one."""
        if self._rate_from is None or not self.total:
            return None
        since_s, since = self._rate_from
        if self.done <= since or now <= since_s:
            return None
        return (self.total - self.done) * (now - since_s) / (self.done - since)

    def finish(self) -> None:
        """The block ended: the bar shows the last count (full, for a phase with no
        total); a phase that printed plain lines says it is done."""
        self.close()
        if self._bar is not None:
            total = self.total if self.total else max(self.done, 1.0)
            self._bar.update(self._task, completed=self.done if self.total else total,
                             total=total, count=self._count(), detail=self.detail)
        elif self._line_s is not None and self._line_share != 1.0:
            self._say(f"{self.what}: done in {time.monotonic() - self._start_s:.0f} s")

    def close(self) -> None:
        """No more lines from the phase's thread (idempotent)."""
        self._closed.set()
        with self._lock:  # a line being printed is whole before the block goes on
            pass


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@contextmanager
def phase(what: str, total: float | None = None, unit: str = "",
          say: Callable[[str], None] | None = None) -> Iterator[Phase]:
    """Show a phase of work while the block runs: a bar on stderr when it is a terminal,
    else plain lines given to `say` (default: printed to stderr). total: the units of work
    (None: not known; the bar then only moves); unit: their name ("epochs", "s")."""
    bar = _bar(Console(file=sys.stderr)) if is_terminal(sys.stderr) else None
    shown = Phase(what, total, unit, bar, say or _to_stderr)
    if bar is not None:
        bar.start()
    try:
        yield shown
        shown.finish()
    finally:
        shown.close()
        if bar is not None:
            bar.stop()


class StatusDisplay:
    """live's status, shown with `show()` about once a second: on a terminal (stdout) one
    panel rewritten in place (rich Live; what the run prints meanwhile goes above it),
    else its plain line, as ever."""

    def __init__(self, panel: Callable[[], RenderableType], line: Callable[[], str]):
        self._panel, self._line = panel, line
        self._live: Live | None = None

    def __enter__(self) -> StatusDisplay:
        if is_terminal(sys.stdout):
            self._live = Live(console=Console(file=sys.stdout), auto_refresh=False,
                              redirect_stdout=True, redirect_stderr=is_terminal(sys.stderr))
            self._live.start()
        return self

    def show(self) -> None:
        if self._live is not None:
            self._live.update(self._panel(), refresh=True)
        else:
            print("  " + self._line(), flush=True)

    def __exit__(self, *exc) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
