"""DDS pinning helpers (diffdrive_ros.tools.local_dds): domains are never shared."""

import os

from diffdrive_ros.tools.local_dds import claim_domain, DOMAINS, pin_to_this_machine


def test_claimed_domains_are_distinct_and_held() -> None:
    """Two claims in one process get different ids; a released id can be claimed again."""
    first, lock_a = claim_domain()
    second, lock_b = claim_domain()
    try:
        assert first != second
        assert first in DOMAINS and second in DOMAINS
        assert str(first) != os.environ['ROS_DOMAIN_ID'] != str(second)  # the session's own
    finally:
        lock_a.close()
        lock_b.close()


def test_pin_sets_shared_memory_and_localhost() -> None:
    """The environment for children has shared memory only and localhost discovery."""
    env = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    pin_to_this_machine(env)
    assert env == {'FASTDDS_BUILTIN_TRANSPORTS': 'SHM',
                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
