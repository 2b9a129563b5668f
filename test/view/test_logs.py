"""The view's log lines: one printable line each, and a flood from one client held back."""

import logging
from typing import List

from diffdrive_ros.view.logs import BURST, escaped, PERIOD_S, Throttle, TOTAL


def _logger(throttle: Throttle) -> tuple:
    lines: List[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(self.format(record))

    handler = Keep()
    handler.addFilter(throttle)
    logger = logging.Logger('foxglove-test')
    logger.addHandler(handler)
    return logger, lines


def test_ten_thousand_lines_alike_are_five_then_one_count() -> None:
    """The SDK's line per unknown channel of one subscribe (10,003 lines before)."""
    now = [0.0]
    logger, lines = _logger(Throttle(clock=lambda: now[0]))
    for i in range(10_000):
        logger.warning('Client 127.0.0.1:%d attempted to subscribe to unknown channel: %d',
                       40000, i)
    assert len(lines) == BURST
    now[0] = PERIOD_S
    logger.warning('Client 127.0.0.1:40000 attempted to subscribe to unknown channel: 1')
    assert len(lines) == BURST + 1
    assert lines[-1].endswith(f'[{10_000 - BURST} earlier lines held back]')


def test_lines_of_every_kind_are_bounded_too() -> None:
    """Lines that differ in their words (a peer's strings) count against TOTAL."""
    logger, lines = _logger(Throttle(clock=lambda: 0.0))
    for word in (f'op-{chr(97 + i % 26)}{chr(97 + i // 26 % 26)}' for i in range(500)):
        logger.warning('Invalid message: unknown op %s', word)
    assert len(lines) == TOTAL


def test_a_peers_newline_cannot_forge_a_line() -> None:
    """Newlines and control bytes in what a client sent are escaped; long text is cut."""
    logger, lines = _logger(Throttle())
    logger.warning('Invalid message: %s', 'x\n[ERROR] [fleet_node]: FORGED\r\x1b[31m')
    assert lines == ['Invalid message: x\\n[ERROR] [fleet_node]: FORGED\\r\\x1b[31m']
    assert escaped('a' * 1000) == 'a' * 300 + '...'
