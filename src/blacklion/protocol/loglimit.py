"""Repeated log lines, aggregated: the first few of a kind, then a count.

A peer that misbehaves on purpose (20 000 refused registrations, a flood of bad frames) must
not fill the controller's log and ``summary.json`` with one line each. Each kind of line (a
refusal, a rejected frame, ...) is logged the first ``first`` times; after that its lines are
counted, and one line says how many were left out — every ``every_s`` of the caller's clock
while they keep coming, and once more at the end (``flush``).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class _Kind:
    shown: int = 0
    hidden: int = 0  # left out since the last summary line
    since: float = 0.0  # when the first of those was left out


class LogLimiter:
    def __init__(self, first: int = 5, every_s: float = 10.0):
        self.first, self.every_s = first, every_s
        self._kinds: dict[str, _Kind] = {}
        self.suppressed = 0  # every line left out, all kinds

    def lines(self, kind: str, text: str, now: float) -> list[str]:
        """What to log for one more line of ``kind``: the line itself, a summary of those left
        out (if one is due), or nothing."""
        k = self._kinds.setdefault(kind, _Kind())
        if k.shown < self.first:
            k.shown += 1
            return [text]
        if not k.hidden:
            k.since = now
        k.hidden += 1
        self.suppressed += 1
        if now - k.since >= self.every_s:
            return [self._summary(kind, k)]
        return []

    def flush(self) -> list[str]:
        """The summary lines still owed (at the end of the run)."""
        return [self._summary(kind, k) for kind, k in self._kinds.items() if k.hidden]

    def _summary(self, kind: str, k: _Kind) -> str:
        text = f"{kind}: {k.hidden} more like the above not logged"
        k.hidden = 0
        return text
