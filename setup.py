"""Build script for the diffdrive_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'diffdrive_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'bench']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/urdf', glob('urdf/*.xacro')),
        ('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz')),
        ('share/' + PACKAGE + '/maps', glob('maps/*.yaml') + glob('maps/*.pgm')),
        ('share/' + PACKAGE + '/foxglove', glob('foxglove/*.json')),
    ],
    install_requires=['setuptools', 'numpy', 'mcap', 'pyyaml'],
    zip_safe=True,
    maintainer='diffdrive_ros maintainers',
    maintainer_email='maintainers@users.noreply.github.com',
    description='Simulated differential-drive base for ROS 2 Jazzy.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'base_node = diffdrive_ros.nodes.console:base_node',
            'fleet_node = diffdrive_ros.nodes.console:fleet_node',
            'wander_node = diffdrive_ros.nodes.console:wander_node',
            'trajectory_node = diffdrive_ros.nodes.console:trajectory_node',
            'policy_node = diffdrive_ros.nodes.console:policy_node',
            'replay = diffdrive_ros.tools.replay:main',
            'play = diffdrive_ros.tools.play:main',
            'record = diffdrive_ros.tools.record:main',
            'plot = diffdrive_ros.tools.plot:main',
            'demo = diffdrive_ros.tools.demo:main',
            'calibrate = diffdrive_ros.tools.calibrate:main',
            'calibration_demo = diffdrive_ros.tools.calibration_demo:main',
            'view = diffdrive_ros.tools.view:main',
        ],
    },
)
