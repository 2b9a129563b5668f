"""The QoS a raw subscriber takes: it matches every publisher; the view's is best effort."""

from types import SimpleNamespace
from typing import List

from diffdrive_ros.bag.qos import subscription_qos
import pytest


def _publishers(*kinds: str) -> List[SimpleNamespace]:
    """Return publisher infos: 'reliable' or 'best_effort', '+latched' for transient local."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    out = []
    for kind in kinds:
        qos = QoSProfile(depth=10)
        qos.reliability = (ReliabilityPolicy.BEST_EFFORT if kind.startswith('best_effort')
                           else ReliabilityPolicy.RELIABLE)
        if kind.endswith('+latched'):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        out.append(SimpleNamespace(qos_profile=qos))
    return out


@pytest.mark.parametrize('kinds, best_effort, reliable, latched', [
    ((), False, True, False),
    (('reliable', 'reliable'), False, True, False),
    (('reliable', 'best_effort'), False, False, False),
    (('reliable+latched', 'reliable+latched'), False, True, True),
    (('reliable+latched', 'reliable'), False, True, False),
    (('best_effort+latched',), False, False, True),
    # the view: best effort, except where every publisher latches
    ((), True, False, False),
    (('reliable', 'reliable'), True, False, False),
    (('reliable+latched',), True, True, True),
    (('reliable+latched', 'reliable'), True, False, False),
])
def test_the_subscriber_matches_every_publisher(kinds: tuple, best_effort: bool,
                                                reliable: bool, latched: bool) -> None:
    """Best effort if one publisher is (or the view asks), transient local only if all are."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    qos = subscription_qos(_publishers(*kinds), depth=7, best_effort=best_effort)
    assert qos.depth == 7
    assert (qos.reliability == ReliabilityPolicy.RELIABLE) is reliable
    assert (qos.durability == DurabilityPolicy.TRANSIENT_LOCAL) is latched
