"""
Velocity commands as the nodes take them: raw records in, commands and their problems out.

The ROS-free half of the one command intake of ``base_node`` and ``fleet_node``
(:mod:`diffdrive_ros.nodes.intake` is the ROS half). One call decodes every record of a tick,
of every robot, with numpy (:func:`diffdrive_ros.bag.cdr.twist_batch`: plain CDR of either
byte order, as rclpy reads it), record by record: a record that cannot be read is refused
alone, so one bad publisher stops no other robot. Each command's time follows the one stamp
policy (:func:`diffdrive_ros.core.stamps.command_times`): a stamp far from the receive time
falls back to the receive time, and no time is later than the receipt.

What was refused is worded here, the same words for one base or a fleet, and reported at most
once per :data:`REPORT_EVERY_S` (:class:`ProblemReport`), naming every robot concerned since
the last report. A robot named ``''`` (``base_node``, the fleet of one) is not named.
"""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

from diffdrive_ros.bag import cdr
from diffdrive_ros.core.limits import command_problem
from diffdrive_ros.core.stamps import command_times, STAMP_TOLERANCE_NS
from diffdrive_ros.core.units import NS_PER_S
import numpy as np
from numpy.typing import ArrayLike

#: Shortest time between two reports of one kind (dropped commands, disbelieved stamps), s.
REPORT_EVERY_S = 5.0

_NON_FINITE_OTHER = 'non-finite field (linear.y, linear.z, angular.x or angular.y)'


class Commands(NamedTuple):
    """
    The commands of one batch of records, in the order taken.

    :param robots: ``(n,)`` robot index of each record.
    :param linear: ``(n, 3)`` decoded linear velocities (NaN where unreadable).
    :param angular: ``(n, 3)`` decoded angular velocities (NaN where unreadable).
    :param times_ns: ``(n,)`` int64 time of each command (:func:`.stamps.command_times`).
    :param usable: ``(n,)`` readable and every field finite: what may go to the simulator.
    :param status: ``(n,)`` :data:`diffdrive_ros.bag.cdr.DECODED` or why it is unreadable.
    :param kinds: ``(n,)`` encapsulation kind of each record.
    :param sizes: ``(n,)`` byte size of each record.
    :param stamp_ns: ``(n,)`` the ``header.stamp`` of each record (0: unstamped).
    :param received_ns: ``(n,)`` the receive time of each record.
    :param replaced: ``(n,)`` stamps not believed (the receive time was used).
    """

    robots: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    times_ns: np.ndarray
    usable: np.ndarray
    status: np.ndarray
    kinds: np.ndarray
    sizes: np.ndarray
    stamp_ns: np.ndarray
    received_ns: np.ndarray
    replaced: np.ndarray

    @property
    def v(self) -> np.ndarray:
        """Return ``linear.x`` of each command."""
        return self.linear[:, 0]

    @property
    def omega(self) -> np.ndarray:
        """Return ``angular.z`` of each command."""
        return self.angular[:, 2]


def decode_commands(records: Sequence[bytes], robots: ArrayLike, received_ns: ArrayLike,
                    stamped: bool, tolerance_ns: int = STAMP_TOLERANCE_NS) -> Commands:
    """
    Decode one batch of raw cmd_vel records and time each command.

    :param records: the serialized messages (CDR with its 4-byte encapsulation header).
    :param robots: the robot index of each record.
    :param received_ns: each record's receive time on the node clock, ns.
    :param stamped: the records are ``TwistStamped`` (else ``Twist``).
    :param tolerance_ns: the stamp policy's tolerance (:func:`.stamps.command_times`).
    """
    sizes = np.fromiter(map(len, records), dtype=np.int64, count=len(records))
    starts = np.zeros(len(records), dtype=np.int64)
    np.cumsum(sizes[:-1], out=starts[1:])
    batch = cdr.twist_batch(np.frombuffer(b''.join(records), dtype=np.uint8), starts, sizes,
                            stamped)
    received = np.asarray(received_ns, dtype=np.int64)
    stamp = batch.stamp if batch.stamp is not None else np.zeros(len(records), dtype=np.int64)
    times, replaced = command_times(stamp, received, tolerance_ns)
    usable = np.isfinite(batch.linear).all(axis=1) & np.isfinite(batch.angular).all(axis=1)
    return Commands(np.asarray(robots, dtype=np.int64), batch.linear, batch.angular, times,
                    usable, batch.status, batch.kinds, sizes, stamp, received, replaced)


def record_problem(status: int, kind: int, size: int, stamped: bool) -> str:
    """
    Return why a record could not be read, in words.

    :param status: its :attr:`Commands.status` (not ``DECODED``).
    :param kind: its encapsulation kind.
    :param size: its size in bytes.
    :param stamped: it was taken as a ``TwistStamped`` (else a ``Twist``).
    """
    if status == cdr.NO_HEADER:
        return f'a {size}-byte record is not CDR (no encapsulation header)'
    if status == cdr.ENCAPSULATION:
        name = cdr.ENCAPSULATION_NAMES.get(kind, f'0x{kind:02x}')
        return f'encapsulation {name} is not plain CDR (CDR_LE or CDR_BE)'
    return f'a {size}-byte record is too short for a {"TwistStamped" if stamped else "Twist"}'


def command_refusal(linear: Sequence[float], angular: Sequence[float]) -> str:
    """
    Return why a readable command was refused: a non-finite field, or beyond the bound.

    :param linear: its ``linear`` (x, y, z).
    :param angular: its ``angular`` (x, y, z).
    """
    problem = command_problem(float(linear[0]), float(angular[2]))
    if problem is not None:
        return problem
    if not (np.isfinite(linear).all() and np.isfinite(angular).all()):
        return _NON_FINITE_OTHER
    return 'refused by the simulator'


def stamp_problem(stamp_ns: int, received_ns: int, tolerance_ns: int = STAMP_TOLERANCE_NS
                  ) -> Tuple[str, str]:
    """
    Return ``(key, words)`` for a stamp not believed: how far from the receive time, which way.

    :param stamp_ns: the command's ``header.stamp``, ns.
    :param received_ns: its receive time on the node clock, ns.
    :param tolerance_ns: the tolerance it is beyond.
    """
    offset = (float(stamp_ns) - float(received_ns)) / NS_PER_S
    way = 'ahead of' if offset > 0 else 'behind'
    return way, (f'header.stamp {abs(offset):.6g} s {way} the node clock (more than '
                 f'{tolerance_ns / NS_PER_S:g} s)')


class ProblemReport:
    """
    One kind of problem, reported at most once per ``every_s``, naming each robot concerned.

    :meth:`add` notes a problem of a robot; :meth:`line` returns the report when one is due
    (the first problem at once, then at most once per ``every_s``), every problem noted since
    the last report in it, and starts a new window. Problems are grouped by a key; the words
    of the first problem of a key are kept.

    :param head: the report's first words, e.g. ``'cmd_vel dropped: '``.
    :param tail: its last words, e.g. ``'; keeping the last good command'``.
    :param every_s: the shortest time between two reports, s.
    """

    def __init__(self, head: str, tail: str, every_s: float = REPORT_EVERY_S) -> None:
        """Start with nothing noted."""
        self.head = head
        self.tail = tail
        self.every_s = every_s
        self._noted: Dict[str, Tuple[str, List[str]]] = {}
        self._last: Optional[float] = None

    def add(self, key: str, words: str, name: str) -> None:
        """
        Note one problem.

        :param key: the group it belongs to.
        :param words: what is wrong (kept if it is the first of its key in this window).
        :param name: the robot's name (``''``: the one robot of ``base_node``).
        """
        names = self._noted.setdefault(key, (words, []))[1]
        if name not in names:
            names.append(name)

    def line(self, now_s: float, flush: bool = False) -> Optional[str]:
        """
        Return the report if one is due at ``now_s`` (a monotonic time, s), else None.

        :param now_s: the time now, on a clock that does not jump (``time.monotonic()``).
        :param flush: return what is noted even within ``every_s`` of the last report (the
            node stops: nothing noted goes unsaid).
        """
        if not self._noted or (not flush and self._last is not None
                               and now_s - self._last < self.every_s):
            return None
        self._last = now_s
        parts = []
        for words, names in self._noted.values():
            named = [n for n in names if n]
            parts.append(words + (f' for {", ".join(sorted(named))}' if named else ''))
        self._noted = {}
        return self.head + '; '.join(parts) + self.tail
