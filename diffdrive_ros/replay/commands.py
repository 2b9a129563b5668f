"""
The command topics of a bag, decoded, and the notes on what replay leaves out.

A command's time follows the one stamp policy of the nodes,
:func:`diffdrive_ros.core.stamps.command_times`: its receive time (MCAP ``log_time``) for a
Twist; for a TwistStamped its ``header.stamp``, or the receive time when the stamp is zero or is
not believed, and never later than the receive time. The receive times are moved onto the
commands' clock first (:class:`Clock`): stamps in sim time recorded with wall-clock receive
times have a large offset, and a rate when the sim clock ran faster or slower than the wall
clock (``play --rate 0.5``). The offset is the median difference of receive time and stamp; a
stamp is not believed when it is further from its receive time than :data:`STAMP_SLACK_NS` and
than the topic's receive-time span: a flipped bit, a garbage stamp. The rate is the median
slope between the believed stamps (Theil-Sen: a few stamps ahead or behind do not move it), so
the receive times keep their own spacing on the commands' clock, and a stamp ahead of its
receipt is one ahead of the others, not one of a drifting clock. The line is then placed
:data:`ENVELOPE_SIGMAS` robust standard deviations (1.4826 median absolute deviations) above the
stamps' median distance from it, not at the median: a command is stamped before it is received,
so the mapped receipt lies after nearly every stamp, and delivery jitter does not pull half of
the commands earlier than their stamps (which made replay of a bag recorded from a live node
take commands a tick early). A few stamps far ahead do not move it.

A bag whose receive times jump back (recorded on a clock that jumped backwards: a looped bag
played with ``--clock``) keeps the nodes' rule, a command received before the jump never drives:
the commands before the last jump are dropped, with a note
(:func:`diffdrive_ros.core.stamps.received_before_jump`).

A command the node would drop (a non-finite field, a velocity beyond
:data:`diffdrive_ros.core.limits.COMMAND_BOUND`) and a record that does not decode get a NaN
velocity, so the core drops it. Every such command, and every stamp not believed, is counted in
:attr:`Commands.notes`, which replay reports as warnings (:class:`Notes`), for one robot and for
a fleet alike.
"""

from dataclasses import dataclass, field
import fnmatch
from typing import Callable, Dict, List, Optional, Sequence

from diffdrive_ros.bag import cdr
from diffdrive_ros.bag.errors import BagError, UnknownMessageTypeError
from diffdrive_ros.bag.reader import BagReader, RawBatch, TopicInfo, TWIST_TYPES
from diffdrive_ros.core.limits import command_problem, commands_ok
from diffdrive_ros.core.stamps import command_times, received_before_jump
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.core.units import NS_PER_S
import numpy as np

#: A stamp may differ from its receive time (after the bag's median offset) by this much, or by
#: the command topic's receive-time span if longer (sim time at another rate drifts).
STAMP_SLACK_NS = 60 * NS_PER_S

_GLOB = frozenset('*?[')


class ReplayError(BagError):
    """Replay cannot run on this input (no command topic, bad parameter...)."""


class Notes:
    """
    The warnings of one replay: each line once, in order, also passed to ``warn``.

    :param warn: called with each new line (None: only collected).
    """

    def __init__(self, warn: Optional[Callable[[str], None]] = None) -> None:
        """Start with no lines."""
        self.lines: List[str] = []
        self._warn = warn

    def add(self, text: str) -> None:
        """Add a line, unless it is there already."""
        if text not in self.lines:
            self.lines.append(text)
            if self._warn is not None:
                self._warn(text)


def is_glob(pattern: str) -> bool:
    """Return True if a topic pattern has glob characters (``*?[``)."""
    return bool(_GLOB & set(pattern))


def find_command_topic(bag: BagReader, name: str) -> TopicInfo:
    """
    Return the command topic ``name`` (``cmd_vel`` matches ``/cmd_vel``) of a bag.

    :raises ReplayError: listing the bag's topics if there is none.
    :raises UnknownMessageTypeError: if its type is not Twist or TwistStamped, or not CDR.
    """
    candidates = [name] if name.startswith('/') else ['/' + name, name]
    for candidate in candidates:
        info = bag.topics.get(candidate)
        if info is not None:
            break
    else:
        have = peer_text(', '.join(f'{t.name} ({t.type})' for t in bag.topics.values())
                         or 'none', 2000)
        raise ReplayError(f"{bag.path}: no command topic '{name}' (topics: {have}); choose "
                          'one with --topic')
    if info.type not in TWIST_TYPES:
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{peer_text(info.name)}' has message type "
            f"'{peer_text(info.type)}'; replay needs "
            f"{' or '.join(TWIST_TYPES)}")
    if info.serialization_format != 'cdr':
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{peer_text(info.name)}' is encoded as "
            f"'{peer_text(info.serialization_format)}', "
            'not cdr')
    return info


def match_topics(bag: BagReader, patterns: Sequence[str]) -> List[TopicInfo]:
    """
    Return the command topics that the names or globs match, sorted, each checked.

    A pattern without a leading ``/`` also matches with one (``robot*/cmd_vel``).

    :raises ReplayError: if a pattern matches nothing (listing the bag's topics) or two
        topics share a namespace.
    """
    names: List[str] = []
    for pattern in patterns:
        if is_glob(pattern):
            full = pattern if pattern.startswith('/') else '/' + pattern
            found = sorted(t for t in bag.topics if fnmatch.fnmatchcase(t, full))
            if not found:
                have = peer_text(', '.join(bag.topics) or 'none', 2000)
                raise ReplayError(f"{bag.path}: no topic matches '{pattern}' (topics: {have})")
        else:
            found = [find_command_topic(bag, pattern).name]
        names.extend(t for t in found if t not in names)
    infos = [find_command_topic(bag, name) for name in sorted(names)]
    spaces: Dict[str, str] = {}
    for info in infos:
        ns = namespace_of(info.name)
        if ns in spaces:
            raise ReplayError(f"{bag.path}: topics '{peer_text(spaces[ns])}' and "
                              f"'{peer_text(info.name)}' are in one namespace "
                              f"'{peer_text(ns)}': their outputs would clash")
        spaces[ns] = info.name
    return infos


def namespace_of(topic: str) -> str:
    """Return the namespace of a topic, e.g. ``/robot3`` for ``/robot3/cmd_vel``."""
    parent = topic.rsplit('/', 1)[0]
    return parent or '/'


@dataclass(frozen=True)
class Clock:
    """
    A receive time on the commands' clock: ``stamp0 + rate * (t - log0)``, ns.

    :param log0: a receive time, ns.
    :param stamp0: its time on the commands' clock, ns.
    :param rate: commands' seconds per receive second.
    """

    log0: int = 0
    stamp0: int = 0
    rate: float = 1.0

    def __call__(self, log_ns: np.ndarray) -> np.ndarray:
        """Return receive times (ns) on the commands' clock, int64."""
        rel = (np.asarray(log_ns, dtype=np.int64) - self.log0).astype(np.float64)
        return self.stamp0 + np.round(self.rate * rel).astype(np.int64)


@dataclass
class Commands:
    """The decoded commands of one topic, in file order."""

    raw: RawBatch
    time_ns: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    notes: List[str] = field(default_factory=list)  # commands dropped or re-timed, and why
    #: the receive times' clock mapped onto the commands' (identity: unstamped)
    clock: Clock = field(default_factory=Clock)
    #: after a backwards jump of the receive times, the last one after it (the bag's end on
    #: the clock replay keeps: the later times before the jump never come); None: no jump
    end_ns: Optional[int] = None


def read_commands(bag: BagReader, info: TopicInfo) -> Commands:
    """
    Read and decode every command of ``info`` (numpy fast path over the chunks).

    :raises ReplayError: if no command could be read.
    :raises UnknownMessageTypeError: if no record is CDR_LE (PL_CDR and others are refused by
        name rather than decoded wrongly).
    """
    raw = bag.read_raw([info.name])
    stamped = info.type.endswith('TwistStamped')
    if len(raw.log_time_ns) == 0:
        raise ReplayError(f"{bag.path}: topic '{info.name}' has no readable messages")
    kinds = cdr.encapsulation_kinds(raw.data, raw.starts, raw.sizes)
    if not np.any(kinds == cdr.CDR_LE):
        common = int(np.bincount(kinds + 1).argmax()) - 1
        name = cdr.ENCAPSULATION_NAMES.get(common, 'not a CDR header')
        raise UnknownMessageTypeError(
            f"{bag.path}: topic '{info.name}': the messages are encoded as {name} "
            f'(header 00 {common & 0xff:02x}); replay parses only CDR_LE')
    linear, angular, stamp = cdr.twist_records(raw.data, raw.starts, raw.sizes, stamped,
                                               invalid='nan', kinds=kinds)
    unreadable = int(np.count_nonzero(kinds != cdr.CDR_LE))
    good = np.isfinite(linear).all(axis=1) & np.isfinite(angular).all(axis=1)
    v = np.where(good, linear[:, 0], np.nan)
    omega = np.where(good, angular[:, 2], np.nan)
    refused = ~commands_ok(v, omega)
    where = f"{bag.path}: topic '{info.name}'"
    notes = []
    if unreadable:
        notes.append(f'{where}: {unreadable} commands are not CDR_LE or too short; dropped')
    bad = int(np.count_nonzero(refused)) - unreadable
    if bad:
        first = int(np.argmax(refused & (kinds == cdr.CDR_LE)))
        why = command_problem(float(linear[first, 0]), float(angular[first, 2]))
        if why is None:
            why = 'non-finite field'
        notes.append(f'{where}: {bad} commands dropped as the node drops them (the first at '
                     f'{int(raw.log_time_ns[first])} ns: {why})')
    log = raw.log_time_ns.astype(np.int64)
    jumped = received_before_jump(log) & np.isfinite(v)
    if np.any(jumped):
        # the nodes' rule: a command received before a backwards clock jump never drives
        last = int(np.flatnonzero(jumped)[-1])
        notes.append(f'{where}: the receive times jump back by '
                     f'{(int(log[:last + 1].max()) - int(log[last + 1])) / NS_PER_S:.3f} s at '
                     f'{int(log[last + 1])} ns (a clock that jumped backwards); the '
                     f'{int(np.count_nonzero(jumped))} commands received before it are dropped, '
                     'as the nodes drop them: replay starts after the jump')
        v = np.where(jumped, np.nan, v)
        omega = np.where(jumped, np.nan, omega)
        end = int(log[last + 1:].max())
    else:
        end = None
    if stamp is None:
        return Commands(raw, log, v, omega, notes, end_ns=end)
    span = float(log.max() - log.min())
    tolerance = int(max(float(STAMP_SLACK_NS), span))
    clock = command_clock(log, stamp, tolerance)
    times, replaced = command_times(stamp, clock(log), tolerance)
    replaced &= np.isfinite(v)
    if np.any(replaced):
        first = int(np.argmax(replaced))
        notes.append(f'{where}: {int(np.count_nonzero(replaced))} commands take their receive '
                     'time: their header.stamp is further from it than '
                     f'{tolerance / NS_PER_S:g} s (the first at {int(raw.log_time_ns[first])} '
                     f'ns, stamped {int(stamp[first])} ns)')
    return Commands(raw, times, v, omega, notes, clock, end)


#: Where :func:`command_clock` puts the mapped receipt above the stamps' median distance from
#: the fitted line, in robust standard deviations of that distance (a stamp precedes its
#: receipt; the jitter of delivery spreads the distances).
ENVELOPE_SIGMAS = 3.0

#: Stamps the rate of :func:`command_clock` is estimated from, at most (evenly spread).
_RATE_SAMPLES = 256


def command_clock(log_ns: np.ndarray, stamp_ns: np.ndarray, tolerance_ns: int) -> Clock:
    """
    Return the map of receive times onto the stamps' clock (see the module docstring).

    :param log_ns: the receive times, ns.
    :param stamp_ns: the stamps, ns (0: unstamped, not used).
    :param tolerance_ns: stamps further than this from the median offset are not used.
    """
    used = np.flatnonzero(stamp_ns != 0)
    if not used.size:
        return Clock()
    log = log_ns[used].astype(np.float64)
    diff = log - stamp_ns[used].astype(np.float64)
    offset = float(np.median(diff))
    keep = used[np.abs(diff - offset) <= tolerance_ns]
    log0 = int(log_ns[used[0]])
    if keep.size < 3:
        return Clock(log0, int(round(log0 - offset)))
    pick = keep[np.unique(np.linspace(0, keep.size - 1, min(keep.size, _RATE_SAMPLES))
                          .astype(np.int64))]
    x = (log_ns[pick] - log0).astype(np.float64)
    y = (stamp_ns[pick] - log0).astype(np.float64)
    i, j = np.triu_indices(len(pick), 1)
    dx = x[j] - x[i]
    ok = dx > 0
    rate = float(np.median((y[j] - y[i])[ok] / dx[ok])) if np.any(ok) else 1.0
    if not np.isfinite(rate) or rate <= 0:
        rate = 1.0
    rel = (log_ns[keep] - log0).astype(np.float64)
    above = (stamp_ns[keep] - log0).astype(np.float64) - rate * rel
    middle = float(np.median(above))
    spread = 1.4826 * float(np.median(np.abs(above - middle)))
    start = middle + ENVELOPE_SIGMAS * spread
    return Clock(log0, log0 + int(round(start)), rate)
