"""PolicyDriver, policy_node's logic with no ROS: pairing, goals and frames, one policy call."""

from diffdrive_ros.learn.driver import PolicyDriver, WAITING_SCANS
from diffdrive_ros.learn.observation import goal_in_frame, ObservationConfig, observe
from diffdrive_ros.learn.policy import StraightToGoal
import numpy as np

CFG = ObservationConfig(beams=4)


class Recorder:
    """A policy that records its calls and returns row numbers as v."""

    def __init__(self) -> None:
        self.calls = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls.append(obs.copy())
        return np.stack([np.arange(obs.shape[0]) * 0.1, np.zeros(obs.shape[0])], axis=-1)


def _driver(n=2, policy=None):
    policy = policy or Recorder()
    return PolicyDriver(n, policy, CFG, 0.3), policy


def test_a_scan_waits_for_the_odometry_of_its_stamp_and_is_used_once() -> None:
    driver, policy = _driver(1)
    driver.take_odometry(0, 100, 'odom', [0.0, 0.0, 0.0], [0.0, 0.0])
    driver.set_goal(0, 'odom', [2.0, 0.0])
    driver.take_scan(0, 200, np.ones(8))
    assert driver.commands().robots.size == 0  # the odometry of 200 is still to come
    driver.take_odometry(0, 200, 'odom', [1.0, 0.0, 0.0], [0.5, 0.1])
    driver.take_odometry(0, 300, 'odom', [1.5, 0.0, 0.0], [0.5, 0.1])
    out = driver.commands()
    assert out.robots.tolist() == [0] and out.stamps_ns.tolist() == [200]
    want = observe(CFG, np.ones((1, 8)), goal_in_frame([[1.0, 0.0, 0.0]], [[2.0, 0.0]]),
                   [[0.5, 0.1]])
    np.testing.assert_array_equal(policy.calls[0], want)  # the pose of stamp 200, not 300
    assert driver.commands().robots.size == 0  # used once


def test_one_call_for_every_ready_robot_and_no_goal_no_command() -> None:
    driver, policy = _driver(3)
    for i in range(3):
        driver.take_odometry(i, 10, f'r{i}/odom', [0.0, float(i), 0.0], [0.0, 0.0])
        driver.take_scan(i, 10, np.ones(8))
    driver.set_goal(0, 'r0/odom', [3.0, 0.0])
    driver.set_goal(2, 'r2/odom', [3.0, 2.0])
    out = driver.commands()
    assert out.robots.tolist() == [0, 2] and len(policy.calls) == 1
    assert policy.calls[0].shape == (2, 4 + 5)


def test_goal_frames_map_needs_map_to_odom_others_refused() -> None:
    driver, policy = _driver(1)
    driver.take_odometry(0, 10, 'r0/odom', [0.0, 0.0, 0.0], [0.0, 0.0])
    assert driver.goal_problem(0, 'r0/odom') is None and driver.goal_problem(0, 'map') is None
    assert "frame 'base_link'" in driver.goal_problem(0, 'base_link')
    driver.set_goal(0, 'map', [2.0, 1.0])
    driver.take_scan(0, 10, np.ones(8))
    assert driver.commands().robots.size == 0  # no map -> odom yet: it waits
    driver.set_map_to_odom(0, [1.0, 0.0, np.pi / 2])
    assert driver.commands().robots.tolist() == [0]
    # the goal (2, 1) in map is (1, -1) in odom (odom is at (1, 0), turned by pi / 2)
    np.testing.assert_allclose(policy.calls[0][0, 4] * CFG.goal_scale, np.sqrt(2), atol=1e-6)


def test_a_reached_goal_gives_one_zero_command_then_none() -> None:
    driver, _ = _driver(1, StraightToGoal(CFG))
    driver.take_odometry(0, 10, 'odom', [1.9, 0.0, 0.0], [0.0, 0.0])
    driver.set_goal(0, 'odom', [2.0, 0.0])
    driver.take_scan(0, 10, np.ones(8))
    out = driver.commands()
    assert out.reached.tolist() == [True] and out.v.tolist() == [0.0] and not driver.has_goal(0)
    driver.take_odometry(0, 20, 'odom', [1.9, 0.0, 0.0], [0.0, 0.0])
    driver.take_scan(0, 20, np.ones(8))
    assert driver.commands().robots.size == 0


def test_a_failing_policy_gives_zero_commands_and_one_line() -> None:
    def broken(obs):
        raise RuntimeError('no\nway')
    driver, _ = _driver(1, broken)
    driver.take_odometry(0, 10, 'odom', [0.0, 0.0, 0.0], [0.0, 0.0])
    driver.set_goal(0, 'odom', [2.0, 0.0])
    driver.take_scan(0, 10, np.ones(8))
    out = driver.commands()
    assert out.v.tolist() == [0.0] and 'RuntimeError' in out.error and '\n' not in out.error


def test_after_a_backwards_clock_jump_the_robot_acts_on_the_new_time() -> None:
    """
    A backwards jump of the odometry's clock: the robot acts on the new time.

    Failed before: a scan older than the last one used was dropped, forever (a looped bag, a
    restarted simulator on use_sim_time: the robot never got a command again).
    """
    driver, policy = _driver(1)
    driver.set_goal(0, 'odom', [2.0, 0.0])
    for stamp in (100, 200):
        driver.take_odometry(0, stamp, 'odom', [stamp / 1000, 0.0, 0.0], [0.5, 0.0])
    driver.take_scan(0, 200, np.ones(8))
    assert driver.commands().stamps_ns.tolist() == [200]
    driver.take_odometry(0, 50, 'odom', [0.0, 0.0, 0.0], [0.0, 0.0])  # the clock went back
    driver.take_scan(0, 50, np.ones(8))
    out = driver.commands()
    assert out.stamps_ns.tolist() == [50]
    want = observe(CFG, np.ones((1, 8)), goal_in_frame([[0.0, 0.0, 0.0]], [[2.0, 0.0]]),
                   [[0.0, 0.0]])
    np.testing.assert_array_equal(policy.calls[-1], want)  # the new pose, none from before
    driver.take_scan(0, 150, np.ones(8))  # odometry of 150 only from before the jump
    assert driver.commands().robots.size == 0


def test_one_robots_huge_goal_does_not_stop_the_others() -> None:
    """
    A robot whose observation is not finite gets a zero command; the others their policy's.

    Failed before: a finite goal past float32's range made that row's observation inf, a ReLU
    network's output NaN, and the whole call's commands zero: one robot's goal_pose stopped
    every robot.
    """
    rng = np.random.default_rng(3)
    w1, w2 = rng.normal(size=(9, 8)), rng.normal(size=(8, 2))

    def relu_mlp(obs):  # as Stable-Baselines3's SAC networks are
        return np.tanh(np.maximum(obs @ w1, 0.0) @ w2)
    driver = PolicyDriver(2, relu_mlp, CFG, 0.3)
    for i, goal in enumerate(([2.0, 1.0], [1e40, 0.0])):
        driver.take_odometry(i, 10, f'r{i}/odom', [0.0, 0.0, 0.0], [0.1, 0.0])
        driver.set_goal(i, f'r{i}/odom', goal)
        driver.take_scan(i, 10, np.ones(8))
    out = driver.commands()
    want = relu_mlp(observe(CFG, np.ones((1, 8)), [[2.0, 1.0]], [[0.1, 0.0]]))[0]
    np.testing.assert_allclose([out.v[0], out.omega[0]], want)
    assert out.failed.tolist() == [False, True] and [out.v[1], out.omega[1]] == [0.0, 0.0]
    assert 'not finite' in out.error and '\n' not in out.error


def test_a_robot_that_waits_for_odometry_or_map_to_odom_says_why() -> None:
    """
    A robot that waits for its odometry or its map -> odom is named, with why.

    Failed before (no such method): a robot with a goal and scans but no odometry, or a map
    goal and no map -> odom, waited in silence: policy_node gave no command and no line.
    """
    driver, _ = _driver(2)
    driver.set_goal(0, 'map', [2.0, 0.0])
    driver.set_goal(1, 'map', [2.0, 0.0])
    driver.take_odometry(1, 0, 'r1/odom', [0.0, 0.0, 0.0], [0.0, 0.0])
    for k in range(1, WAITING_SCANS + 2):
        assert driver.waiting() == []  # not before WAITING_SCANS scans went unused
        driver.take_odometry(1, k, 'r1/odom', [0.0, 0.0, 0.0], [0.0, 0.0])
        for i in range(2):
            driver.take_scan(i, k, np.ones(8))
        assert driver.commands().robots.size == 0
    assert driver.waiting() == [(0, 'no odometry came'), (1, "no map -> 'r1/odom' came")]
    driver.set_map_to_odom(1, [0.0, 0.0, 0.0])
    assert driver.commands().robots.tolist() == [1]
    assert driver.waiting() == [(0, 'no odometry came')]
