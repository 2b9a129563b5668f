"""
``view --bag BAG``: a recorded bag served to the viewer as a player.

The bag's messages go out on their channels at the bag's pace (``--rate``, ``--loop``), with the
schema text the bag holds and their recorded receive times, and the server's time follows the
bag. The server offers playback control with the bag's time range, so Foxglove shows its
player bar: play, pause, speed and seek (a seek reads the bag again from the start up to the
asked time). The robots' models come from the bag's ``joint_states`` as they do live. A
damaged bag plays what is readable; what was lost is said in one line after the first pass,
as ``play`` says it. Playing starts when the first client subscribes to a topic, so a
viewer that connects after the server starts sees the bag from its first message.

A client's controls are bounded by the bag: a seek outside its span goes to its start or end (a
seek to 0 had scheduled the first message 31 years ahead), and a speed that is not finite and
positive, or is past ``MAX_SPEED``, is refused in one line, the playback going on at the speed
it had (a speed of +inf, or 1e38, sent the whole bag at once).
"""

import math
import threading
import time
from typing import Any, Callable, Dict, Optional

from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.view.channels import Channels
from diffdrive_ros.view.logs import escaped
from diffdrive_ros.view.robots import Robots
from diffdrive_ros.view.topics import robot_namespace

#: How often the player wakes while waiting (to see pause, seek or stop), s.
_WAKE_S = 0.05
_LATCHED = {'/tf_static', '/map'}
#: The fastest playback (a client's speed, ``--rate``): 1e38, a float32 a client can send, is
#: finite and sent the whole bag in one burst as +inf did.
MAX_SPEED = 100.0
#: What a playback speed must be, said when one is refused.
SPEEDS = f'finite and > 0, at most {MAX_SPEED:g}'


def speed_ok(speed: float) -> bool:
    """Whether ``speed`` is a playback speed the player takes (finite, > 0, <= MAX_SPEED)."""
    return math.isfinite(speed) and 0.0 < speed <= MAX_SPEED


class Player:
    """
    Play one bag on a server's channels.

    :param bag: the open bag.
    :param channels: the server's channels.
    :param robots: the robots' models.
    :param rate: the playback speed factor.
    :param loop: play again from the start after the end.
    :param report: called once with the one-line account of lost messages, if any.
    :param warn: called with the line that refuses a client's playback speed, or a topic of the
        bag whose type is not that of the view's own channel of that name (``/tf``).
    """

    def __init__(self, bag: BagReader, channels: Channels, robots: Robots, rate: float = 1.0,
                 loop: bool = False, report: Optional[Callable[[str], None]] = None,
                 warn: Callable[[str], None] = lambda line: None) -> None:
        """Advertise every topic of the bag."""
        self.bag = bag
        self._warn = warn
        self.channels = channels
        self.robots = robots
        self.speed = rate
        self.loop = loop
        self._report = report
        self.playing = True
        self.now_ns = bag.start_time_ns
        self.played = 0
        self.passes = 0
        self._seek: Optional[int] = None
        self._wake = threading.Event()
        self.server: Any = None
        self.foxglove: Any = None
        self.topics: Dict[str, str] = {}
        for name, info in sorted(bag.topics.items()):
            if not info.definition or info.serialization_format != 'cdr':
                continue
            own = channels.topics().get(name)
            if own is not None and own != info.type:  # the view's own /tf: one schema a channel
                warn(f"not playing '{escaped(name)}': its type '{escaped(info.type)}' is not "
                     f"that of the view's own '{escaped(name)}' ({own})")
                continue
            latched = name in _LATCHED or name.endswith('robot_description')
            channels.advertise(name, info.type, info.definition, latched=latched)
            self.topics[name] = info.type
            namespace = robot_namespace(name)
            if namespace is not None:
                robots.add(namespace, name, bag.start_time_ns)

    @property
    def time_range(self) -> tuple:
        """Return the bag's first and last receive times, ns."""
        return self.bag.start_time_ns, self.bag.end_time_ns

    # ----------------------------------------------------------------- control (server thread)

    def control(self, request: Any) -> Any:
        """Apply a client's playback control request; return the new playback state."""
        fg = self.foxglove.websocket
        self.playing = request.playback_command == fg.PlaybackCommand.Play
        speed = request.playback_speed
        if speed is not None:
            if speed_ok(speed):
                self.speed = float(speed)
            else:
                self._warn(f'playback speed {speed:g} refused: it must be {SPEEDS}; '
                           f'playing on at {self.speed:g}')
        did_seek = request.seek_time is not None
        if did_seek:
            start, end = self.time_range
            self._seek = min(max(int(request.seek_time), start), end)
            self.now_ns = self._seek
        self._wake.set()
        return self._state(did_seek, request.request_id)

    def _state(self, did_seek: bool = False, request_id: Optional[str] = None) -> Any:
        fg = self.foxglove.websocket
        status = fg.PlaybackStatus.Playing if self.playing else fg.PlaybackStatus.Paused
        return fg.PlaybackState(status=status, current_time=int(self.now_ns),
                                playback_speed=self.speed, did_seek=did_seek,
                                request_id=request_id)

    # ----------------------------------------------------------------- playing

    def run(self, stop: threading.Event) -> None:
        """Play until ``stop`` is set (after the end, without ``loop``, wait for a seek)."""
        start = self.bag.start_time_ns
        while not stop.is_set() and not self.channels.wanted():
            self.channels.replay()
            stop.wait(_WAKE_S)  # nobody watches yet: play from the start when someone does
        while not stop.is_set():
            skip_to, self._seek = (self._seek if self._seek is not None else start), None
            finished = self._pass(stop, skip_to)
            if not finished:
                continue  # a seek: read again from the start
            self.passes += 1
            if self.passes == 1:
                text = self.bag.report()
                if text and self._report is not None:
                    self._report(text)
            if self.loop:
                continue
            while not stop.is_set() and self._seek is None:
                self.channels.replay()
                self._wake.wait(_WAKE_S)
                self._wake.clear()

    def _pass(self, stop: threading.Event, skip_to: int) -> bool:
        """Play the bag from ``skip_to``; False if a seek interrupted it."""
        anchor_bag, anchor_wall = skip_to, time.monotonic()
        for msg in self.bag.messages():  # all: the reader then counts what was lost
            if msg.log_time_ns < skip_to or msg.topic not in self.topics:
                continue
            while True:
                self.channels.replay()
                if stop.is_set():
                    return True
                if self._seek is not None:
                    return False
                if not self.playing:
                    anchor_bag, anchor_wall = self.now_ns, time.monotonic()
                    self._wake.wait(_WAKE_S)
                    self._wake.clear()
                    continue
                due = anchor_wall + (msg.log_time_ns - anchor_bag) * 1e-9 / self.speed
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                self._wake.wait(min(wait, _WAKE_S))
                if self._wake.is_set():
                    self._wake.clear()
                    anchor_bag, anchor_wall = self.now_ns, time.monotonic()
            self.now_ns = msg.log_time_ns
            self.channels.log(msg.topic, msg.data, msg.log_time_ns)
            self.robots.feed(msg.topic, msg.data, msg.log_time_ns)
            self.played += 1
            if self.server is not None:
                self.server.broadcast_time(msg.log_time_ns)
        return True
