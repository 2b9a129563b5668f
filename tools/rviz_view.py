"""
Draw what RViz shows for diffdrive_ros: the robot model's frames and a recorded run.

Two steps (``make rviz-view`` runs both; ``make docs-pictures`` copies the picture to
``docs/rviz_view.png``)::

    python tools/rviz_view.py record out/rviz_view/bag --duration 24
    python tools/rviz_view.py draw out/rviz_view/bag -o out/rviz_view/rviz_view.png

``record`` runs ``base_node`` (config/base.yaml), ``trajectory_node`` (config/figure_eight.yaml,
one 20 s lap) and ``record`` on a ROS domain of its own and records ``/tf``, ``joint_states``,
``odom`` and ``reference_path``. ``draw`` expands ``urdf/diffdrive.urdf.xacro`` with xacro,
parses it with urdf_parser_py and draws, with matplotlib: the model from above and from the
side with every link frame (the URDF's joint origins and axes), and the run in ``odom``: the
reference path, the ``odom -> base_link`` track from ``/tf``, and the model placed by forward
kinematics of the URDF (``/tf`` pose, ``joint_states`` angles about the joint axes) at
instants through the lap. Decoding ``/tf`` needs tf2_msgs (``make tf2_msgs``).
"""

import argparse
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
XACRO_FILE = REPO / 'urdf' / 'diffdrive.urdf.xacro'
TOPICS = ('/tf', 'joint_states', 'odom', 'reference_path')
NS = 1_000_000_000


# -- kinematics of the URDF ----------------------------------------------------------------------

def _rpy(roll: float, pitch: float, yaw: float) -> Any:
    import numpy as np
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _transform(xyz: Sequence[float] = (0.0, 0.0, 0.0),
               rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> Any:
    import numpy as np
    t = np.eye(4)
    t[:3, :3] = _rpy(*rpy)
    t[:3, 3] = xyz
    return t


def _axis_angle(axis: Sequence[float], angle: float) -> Any:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues), as a 4x4 transform."""
    import numpy as np
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.eye(4)
    t[:3, :3] = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    return t


def _origin(element: Any) -> Any:
    origin = getattr(element, 'origin', None)
    if origin is None:
        return _transform()
    return _transform(origin.xyz or (0, 0, 0), origin.rpy or (0, 0, 0))


def link_transforms(robot: Any, root_pose: Any, angles: Dict[str, float]) -> Dict[str, Any]:
    """
    Forward kinematics: each link's 4x4 pose from the root's pose and the joint angles.

    :param robot: the parsed URDF.
    :param root_pose: 4x4 pose of the root link (``odom -> base_link`` from ``/tf``).
    :param angles: continuous/revolute joint angles by joint name (``joint_states``).
    """
    poses = {robot.get_root(): root_pose}
    pending = list(robot.joints)
    while pending:
        joint = next(j for j in pending if j.parent in poses)
        pending.remove(joint)
        t = poses[joint.parent] @ _origin(joint)
        if joint.type in ('continuous', 'revolute'):
            t = t @ _axis_angle(joint.axis, angles.get(joint.name, 0.0))
        poses[joint.child] = t
    return poses


def _hull(points: Any) -> Any:
    """Convex hull (monotone chain) of 2-D points, counter-clockwise."""
    import numpy as np
    pts = sorted(map(tuple, np.round(points, 12)))

    def half(seq: List[Tuple[float, float]]) -> List[Tuple[float, float]]:
        out: List[Tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out
    return np.array(half(pts)[:-1] + half(pts[::-1])[:-1])


def _outline(geometry: Any, pose: Any, plane: Tuple[int, int]) -> Tuple[str, Any]:
    """Project a box, cylinder or sphere placed at ``pose`` onto ``plane`` (axis indices)."""
    import numpy as np
    name = type(geometry).__name__
    if name == 'Sphere':
        return 'circle', (pose[list(plane), 3], geometry.radius)
    if name == 'Box':
        half = np.asarray(geometry.size) / 2
    else:  # Cylinder: its axis is the local z; seen along that axis it is a circle
        normal = ({0, 1, 2} - set(plane)).pop()
        if abs(pose[normal, 2]) > 0.999:
            return 'circle', (pose[list(plane), 3], geometry.radius)
        half = np.array([geometry.radius, geometry.radius, geometry.length / 2])
    corners = np.array([[sx, sy, sz, 1.0] for sx in (-1, 1) for sy in (-1, 1)
                        for sz in (-1, 1)]) * np.append(half, 1.0)
    return 'polygon', _hull((pose @ corners.T)[list(plane)].T)


# -- drawing --------------------------------------------------------------------------------------

_COLORS = {'chassis': '#3373bf', 'wheel': '#222222', 'caster': '#999999'}


def _draw_model(ax: Any, robot: Any, poses: Dict[str, Any], plane: Tuple[int, int],
                alpha: float = 1.0, zorder: int = 2) -> None:
    from matplotlib.patches import Circle, Polygon
    for link in robot.links:
        for visual in (link.visuals or []):
            material = visual.material.name if visual.material is not None else 'chassis'
            kind, shape = _outline(visual.geometry, poses[link.name] @ _origin(visual), plane)
            style = dict(facecolor=_COLORS.get(material, '#3373bf'), edgecolor='black',
                         linewidth=0.6, alpha=alpha, zorder=zorder)
            ax.add_patch(Circle(*shape, **style) if kind == 'circle' else Polygon(shape, **style))


def _draw_frame(ax: Any, pose: Any, plane: Tuple[int, int], length: float, label: str = '',
                zorder: int = 5) -> None:
    """Draw a frame's axes projected on ``plane`` (x red, y green, z blue), with its name."""
    origin = pose[list(plane), 3]
    for axis, color in enumerate(('red', 'green', 'blue')):
        tip = pose[list(plane), axis] * length
        if math.hypot(*tip) > 1e-3 * length:
            ax.annotate('', xy=origin + tip, xytext=origin, zorder=zorder,
                        arrowprops=dict(arrowstyle='-|>', color=color, lw=1.2,
                                        shrinkA=0, shrinkB=0))
    if label:
        ax.annotate(label, origin, xytext=(4, -10), textcoords='offset points', fontsize=7,
                    zorder=zorder + 1)


def _yaw_pose(x: float, y: float, yaw: float) -> Any:
    return _transform((x, y, 0.0), (0.0, 0.0, yaw))


def _quat_yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def load_run(bag: Path) -> Dict[str, Any]:
    """Read the transforms, joint states and reference path of a bag (built message classes)."""
    import numpy as np
    from diffdrive_ros.bag import BagReader
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    tf: Dict[int, Tuple[str, str, float, float, float]] = {}
    joints: Dict[int, Dict[str, float]] = {}
    reference = None
    with BagReader(bag) as reader:
        wanted = [t for t in ('/tf', '/joint_states', '/reference_path') if t in reader.topics]
        for m in reader.messages(wanted):
            if m.topic == '/tf':
                for t in deserialize_message(m.data, TFMessage).transforms:
                    stamp = t.header.stamp.sec * NS + t.header.stamp.nanosec
                    tr = t.transform.translation
                    tf[stamp] = (t.header.frame_id, t.child_frame_id, tr.x, tr.y,
                                 _quat_yaw(t.transform.rotation))
            elif m.topic == '/joint_states':
                js = deserialize_message(m.data, JointState)
                stamp = js.header.stamp.sec * NS + js.header.stamp.nanosec
                joints[stamp] = dict(zip(js.name, js.position))
            else:
                path = deserialize_message(m.data, PathMsg)
                reference = np.array([[p.pose.position.x, p.pose.position.y]
                                      for p in path.poses])
    stamps = sorted(set(tf) & set(joints))
    if not stamps:
        raise SystemExit(f'{bag}: no /tf and joint_states with common stamps')
    return {'stamps': stamps, 'tf': tf, 'joints': joints, 'reference': reference}


def describe(**args: str) -> Any:
    """Expand the xacro file with ``args`` and parse it."""
    import xacro
    from urdf_parser_py.urdf import URDF
    return URDF.from_xml_string(xacro.process_file(str(XACRO_FILE), mappings=args).toxml())


def draw(bag: Path, out: Path, snapshots: int = 8) -> Path:
    """Draw the model (top and side) and the run from ``bag`` into ``out``; return it."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    run = load_run(bag)
    robot = describe()
    fig = plt.figure(figsize=(13, 5.6))
    grid = fig.add_gridspec(2, 2, width_ratios=(1, 1.9), height_ratios=(1.25, 1))
    top, side, world = (fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[1, 0]),
                        fig.add_subplot(grid[:, 1]))

    home = link_transforms(robot, np.eye(4), {})
    for ax, plane, title in ((top, (0, 1), 'robot model from above (URDF)'),
                             (side, (0, 2), 'from the side')):
        _draw_model(ax, robot, home, plane, alpha=0.35)
        labels: Dict[Tuple[float, float], List[str]] = {}
        for name, pose in home.items():  # frames that coincide in this view share one label
            labels.setdefault(tuple(np.round(pose[list(plane), 3], 6)), []).append(name)
        for name, pose in home.items():
            names = labels[tuple(np.round(pose[list(plane), 3], 6))]
            _draw_frame(ax, pose, plane, 0.08, ', '.join(names) if names[0] == name else '')
        ax.set_aspect('equal')
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    wheels = [j for j in robot.joints if j.type == 'continuous']
    radius = robot.link_map[wheels[0].child].collision.geometry.radius
    separation = abs(wheels[0].origin.xyz[1] - wheels[1].origin.xyz[1])
    top.text(0.02, 0.97, f'joints {wheels[0].name}, {wheels[1].name} (axis +y)\n'
             f'r = {radius:g} m, l = {separation:g} m', transform=top.transAxes, fontsize=7,
             va='top')
    top.set_xlim(-0.3, 0.3)
    top.set_ylim(-0.22, 0.22)
    side.set_xlim(-0.3, 0.3)
    side.set_ylim(-0.02, 0.22)
    top.set_xlabel('x (m)')
    side.set_xlabel('x (m)')
    top.set_ylabel('y (m)')
    side.set_ylabel('z (m)')

    stamps = run['stamps']
    track = np.array([run['tf'][s][2:4] for s in stamps])
    if run['reference'] is not None:
        world.plot(*run['reference'].T, '--', color='tab:blue', lw=1,
                   label='reference_path')
    world.plot(*track.T, color='tab:red', lw=1.2, label='odom -> base_link (/tf)')
    for i in np.linspace(0, len(stamps) - 1, snapshots).round().astype(int):
        parent, child, x, y, yaw = run['tf'][stamps[i]]
        poses = link_transforms(robot, _yaw_pose(x, y, yaw), run['joints'][stamps[i]])
        _draw_model(world, robot, poses, (0, 1), alpha=0.8, zorder=3)
        _draw_frame(world, poses[robot.get_root()], (0, 1), 0.15, zorder=6)
        t = (stamps[i] - stamps[0]) / NS
        world.annotate(f'{t:.0f} s', (x, y), xytext=(6, 6), textcoords='offset points',
                       fontsize=7)
    _draw_frame(world, np.eye(4), (0, 1), 0.25, parent)
    last = run['joints'][stamps[-1]]
    world.text(0.02, 0.02, 'wheel angles at the end (joint_states): ' + ', '.join(
        f'{name} {angle:.1f} rad' for name, angle in last.items()),
        transform=world.transAxes, fontsize=7)
    world.set_aspect('equal')
    world.grid(alpha=0.3)
    world.set_xlabel(f'x in {parent} (m)')
    world.set_ylabel(f'y in {parent} (m)')
    world.set_title(f'recorded run: {parent} -> {child} from /tf, the model placed by the '
                    'URDF', fontsize=10)
    world.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f'{out}: {len(robot.links)} links, {len(stamps)} /tf ticks, {snapshots} snapshots')
    return out


# -- recording ------------------------------------------------------------------------------------

def record(bag: Path, duration: float) -> Path:
    """Run base_node, trajectory_node and record for ``duration`` seconds into ``bag``."""
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    env = dict(os.environ)
    pin_to_this_machine(env)
    domain, lock = claim_domain()
    env['ROS_DOMAIN_ID'] = str(domain)
    bin_dir = Path(sys.executable).parent
    config = REPO / 'config'
    commands = [
        [bin_dir / 'record', '-o', bag, '--overwrite', *TOPICS],
        [bin_dir / 'base_node', '--ros-args', '--params-file', config / 'base.yaml'],
        [bin_dir / 'trajectory_node', '--ros-args', '--params-file',
         config / 'figure_eight.yaml', '-p', 'figure_eight.period:=20.0',
         '-p', 'start_delay:=1.0'],
    ]
    bag.parent.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([str(c) for c in cmd], env=env) for cmd in commands]
    try:
        time.sleep(duration)  # the length of the recording: one lap and the start delay
    finally:
        for proc in reversed(procs[1:]):
            proc.send_signal(signal.SIGINT)
        procs[0].send_signal(signal.SIGINT)
        codes = [proc.wait(timeout=30) for proc in procs]
        lock.close()
    if any(codes):
        raise SystemExit(f'a process exited with {codes}')
    return bag


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Parse the command line; run ``record`` or ``draw``."""
    parser = argparse.ArgumentParser(prog='rviz_view.py', description=__doc__.splitlines()[1])
    sub = parser.add_subparsers(dest='command', required=True)
    rec = sub.add_parser('record', help='record a live run')
    rec.add_argument('bag', type=Path)
    rec.add_argument('--duration', type=float, default=22.0)
    dr = sub.add_parser('draw', help='draw the model and a recorded run')
    dr.add_argument('bag', type=Path)
    dr.add_argument('-o', '--output', type=Path, required=True)
    dr.add_argument('--snapshots', type=int, default=8)
    args = parser.parse_args(argv)
    if args.command == 'record':
        record(args.bag, args.duration)
    else:
        draw(args.bag, args.output, args.snapshots)
    return 0


if __name__ == '__main__':
    sys.exit(main())
