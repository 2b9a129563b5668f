r"""
Text a peer sent, made safe to put in a log line or an error message.

A frame id, a topic or type name from the graph, a node name: anything another process chose
can hold a newline (which would forge a log line of its own), a carriage return, a terminal
escape sequence, a bidirectional override, or megabytes. :func:`peer_text` is the one helper
every layer (``messages``, ``nodes``, ``view``) sends such a string through before logging it:
it cuts the text to :data:`PEER_TEXT_LIMIT` characters and escapes every character that is not
printable, and the backslash, as Python's ``repr`` writes them (``\n``, ``\x1b``,
``\u2028``), so the line stays one line and shows what was sent. Standard library only.
"""

from typing import Optional

#: The longest peer text shown, in characters; the rest is counted, not shown.
PEER_TEXT_LIMIT = 200

_NAMED = {'\n': '\\n', '\r': '\\r', '\t': '\\t', '\\': '\\\\'}


def _escape(ch: str) -> str:
    named = _NAMED.get(ch)
    if named is not None:
        return named
    if ch.isprintable():
        return ch
    code = ord(ch)
    return f'\\x{code:02x}' if code < 0x100 else f'\\u{code:04x}' if code < 0x10000 \
        else f'\\U{code:08x}'


def peer_text(value: object, limit: Optional[int] = PEER_TEXT_LIMIT) -> str:
    """
    Return ``value`` as one printable line of at most about ``limit`` characters.

    Non-printable characters (control characters, line and paragraph separators, format
    characters such as bidirectional overrides) and the backslash are escaped; a longer text
    is cut and ends with ``...(N more characters)``.

    :param value: the peer's string (anything else is taken as ``str(value)``).
    :param limit: the most characters of ``value`` shown (None: all, the caller bounds it).
    """
    text = value if isinstance(value, str) else str(value)
    shown = text if limit is None else text[:limit]
    out = shown if shown.isprintable() and '\\' not in shown else ''.join(map(_escape, shown))
    if limit is not None and len(text) > limit:
        out += f'...({len(text) - limit} more characters)'
    return out
