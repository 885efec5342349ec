"""A link's health as LinkStatus records: up, lost (silent too long), back.

`LinkHealth` is pure bookkeeping on times the caller passes in (host monotonic s), so
any driver can use it from its reader thread: call `traffic` when messages arrive,
`disconnected` when the carrier is gone (a TCP connection closed), and `poll`
regularly. Each returns the LinkStatus records to emit: one on every change of
state, and one about every `period_s` with the current rate and message age.
"""

from __future__ import annotations

from collections import deque

from redimu_gcs.records.stream import LinkStatus

RATE_WINDOW_S = 1.0


class LinkHealth:
    """State machine of one link: "lost" until the first message, then "up"; "lost"
    after timeout_s without a message (or at once on a disconnect); "back" on the
    first message after that, then "up" again."""

    def __init__(self, link: str, now_s: float, timeout_s: float = 1.0,
                 period_s: float = 1.0):
        if not timeout_s > 0:
            raise ValueError(f"{link}: timeout_s must be > 0, got {timeout_s}")
        self.link, self.timeout_s, self.period_s = link, float(timeout_s), float(period_s)
        self.state = "none"  # nothing heard yet
        self.messages = 0
        self._heard = False  # whether any message came since the link was opened
        self._opened_s = now_s
        self._last_s: float | None = None
        self._next_report_s = now_s + period_s
        self._window: deque[tuple[float, int]] = deque()  # (arrival s, messages)

    def rate_hz(self, now_s: float) -> float:
        """Messages per s over the last RATE_WINDOW_S."""
        while self._window and self._window[0][0] <= now_s - RATE_WINDOW_S:
            self._window.popleft()
        return sum(n for _, n in self._window) / RATE_WINDOW_S

    def age_s(self, now_s: float) -> float:
        """s since the last message (since the link was opened, if none came yet)."""
        return now_s - (self._last_s if self._last_s is not None else self._opened_s)

    def traffic(self, count: int, now_s: float) -> list[LinkStatus]:
        if count <= 0:
            return []
        self.messages += count
        self._last_s = now_s
        self._window.append((now_s, count))
        if self.state == "up":
            return []
        changed = "back" if self._heard else "up"
        self._heard = True
        self.state = "up"
        return [self._status(changed, now_s)]

    def disconnected(self, now_s: float) -> list[LinkStatus]:
        if self.state == "lost":
            return []
        self.state = "lost"
        return [self._status("lost", now_s)]

    def poll(self, now_s: float) -> list[LinkStatus]:
        out = []
        if self.state in ("up", "none") and self.age_s(now_s) > self.timeout_s:
            self.state = "lost"
            out.append(self._status("lost", now_s))
        if now_s >= self._next_report_s:
            self._next_report_s += self.period_s
            if self._next_report_s <= now_s:  # polled late: do not catch up in a burst
                self._next_report_s = now_s + self.period_s
            if not out and self.state != "none":
                out.append(self._status(self.state, now_s))
        return out

    def _status(self, state: str, now_s: float) -> LinkStatus:
        return LinkStatus(self.link, state, self.rate_hz(now_s), self.age_s(now_s), now_s)
