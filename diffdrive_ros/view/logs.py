"""
The view's log lines: escaped to one line each, and throttled (ROS-free).

The Foxglove SDK logs one line per bad thing a client does: a subscribe message naming 10,000
unknown channels gave 10,003 lines, and every client that goes while messages flow is followed
by hundreds of "Error sending message" lines. Its lines also quote what the client sent. So each
line of the ``foxglove`` logger passes :class:`Throttle`: its text is escaped to one printable line
(:func:`escaped`, also used for the view's own warnings), at most ``BURST`` lines alike (the same
text once its numbers are left out) go out every ``PERIOD_S``, then one line counts those held
back, and at most ``TOTAL`` lines of any kind go out per period. The player's line refusing a
client's playback speed (a client can send thousands) passes its own :class:`Throttle`.
"""

import logging
import re
import time
from typing import Callable, Dict, Optional

#: Lines alike let through per period, then held back and counted.
BURST = 5
#: Lines of any kind let through per period.
TOTAL = 50
#: The period, s.
PERIOD_S = 5.0
#: The longest text of a line, characters (a peer's string can be any length).
LINE_CHARS = 300
#: How many kinds of line are counted at once (a peer's strings make every line a new kind).
KINDS = 256
_NUMBERS = re.compile(r'\d+')


def escaped(text: str, limit: int = LINE_CHARS) -> str:
    """Return ``text`` on one printable line (newlines and control bytes escaped), cut short."""
    out = text[:limit].encode('unicode_escape').decode('ascii')
    return out + ('...' if len(text) > limit else '')


class Throttle(logging.Filter):
    """
    A logging filter: lines escaped, at most ``burst`` alike and ``total`` in all per period.

    The count of the lines held back is said on the first line let through after them.

    :param burst: lines alike per period.
    :param total: lines in all per period.
    :param period: s.
    :param clock: monotonic seconds.
    """

    def __init__(self, burst: int = BURST, total: int = TOTAL, period: float = PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Start with an empty period."""
        super().__init__()
        self._burst, self._total, self._period, self._clock = burst, total, period, clock
        self._start = clock()
        self._passed = 0
        self._kinds: Dict[str, int] = {}  # kind -> lines let through this period
        self.held = 0  # lines held back, not yet said

    def line(self, text: str) -> Optional[str]:
        """Return ``text`` escaped to the line to write, or None if it is held back."""
        now = self._clock()
        if now - self._start >= self._period:
            self._start, self._passed, self._kinds = now, 0, {}
        text = escaped(text)
        kind = _NUMBERS.sub('N', text)
        alike = self._kinds.get(kind, 0)
        if alike >= self._burst or self._passed >= self._total:
            self.held += 1
            return None
        if kind in self._kinds or len(self._kinds) < KINDS:
            self._kinds[kind] = alike + 1
        self._passed += 1
        if self.held:
            text += f' [{self.held} earlier lines held back]'
            self.held = 0
        return text

    def filter(self, record: logging.LogRecord) -> bool:  # noqa: A003
        """Escape the record's text; return whether it goes out."""
        text = self.line(record.getMessage())
        if text is None:
            return False
        record.msg, record.args = text, ()
        return True
