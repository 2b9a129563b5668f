"""
Keep DDS on this machine: shared-memory transport, localhost discovery, a domain of one's own.

Used by ``demo`` for its child processes and by the test session (``test/conftest.py``).
"""

import fcntl
import os
from typing import Dict, IO, MutableMapping, Tuple

#: Domain ids handed out by :func:`claim_domain` (Fast DDS on Linux allows 0..232).
DOMAINS = range(10, 100)


def claim_domain() -> Tuple[int, IO[str]]:
    """
    Claim a free ROS domain id by an exclusive lock file, so parallel runs never share one.

    :returns: the domain id and the lock file handle; keep it open as long as the domain is used.
    :raises RuntimeError: if every id in :data:`DOMAINS` is taken.
    """
    first = DOMAINS.start + os.getpid() % len(DOMAINS)
    for domain in list(range(first, DOMAINS.stop)) + list(DOMAINS):
        handle = open(f'/tmp/diffdrive_ros_domain_{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return domain, handle
    raise RuntimeError(f'no free ROS domain id in {DOMAINS.start}..{DOMAINS.stop - 1}; '
                       'set ROS_DOMAIN_ID')


def pin_to_this_machine(env: MutableMapping[str, str]) -> Dict[str, str]:
    """
    Set the variables that keep Fast DDS traffic on this machine, in place.

    :param env: an environment mapping (``os.environ`` or a copy for a child process).
    :returns: the variables set.
    """
    pinned = {'FASTDDS_BUILTIN_TRANSPORTS': 'SHM', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    env.update(pinned)
    return pinned
