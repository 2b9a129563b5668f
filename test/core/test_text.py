"""Tests of core/text.py: peer text escaped and cut before it is logged."""

from diffdrive_ros.core.text import peer_text, PEER_TEXT_LIMIT
import pytest


@pytest.mark.parametrize('sent,shown', [
    ('robot1/odom', 'robot1/odom'),
    ('odom\n[ERROR] forged', 'odom\\n[ERROR] forged'),
    ('a\rb\tc', 'a\\rb\\tc'),
    ('\x1b[2Kgone', '\\x1b[2Kgone'),
    ('left\u202eright', 'left\\u202eright'),
    ('line\u2028sep', 'line\\u2028sep'),
    ('back\\slash', 'back\\\\slash'),
    ('d\u00e9j\u00e0 vu', 'd\u00e9j\u00e0 vu'),
    ('\U000e0001tag', '\\U000e0001tag'),
])
def test_non_printable_characters_and_the_backslash_are_escaped(sent: str, shown: str) -> None:
    """A peer's control characters come out as Python escapes; printable text is kept."""
    assert peer_text(sent) == shown


def test_a_long_text_is_cut_and_counted() -> None:
    """Only the first PEER_TEXT_LIMIT characters are shown, the rest counted."""
    out = peer_text('x' * (PEER_TEXT_LIMIT + 50))
    assert out == 'x' * PEER_TEXT_LIMIT + '...(50 more characters)'
    assert peer_text('abc', limit=2) == 'ab...(1 more characters)'
    assert peer_text(12) == '12'
