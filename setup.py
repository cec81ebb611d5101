"""ament_python package definition for cleaning_cell (colcon build / pip install)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'cleaning_cell'

# `ros2 run cleaning_cell <name>` runs lib/cleaning_cell/<name>. NODES are rclpy nodes (they
# spin until SIGINT); TOOLS are command-line programs. test/test_colcon_build.py reads both lists.
NODES = [
    'sim_driver = cleaning_cell.nodes.sim_driver:main',
    'perception = cleaning_cell.nodes.perception:main',
    'trajectory_generator = cleaning_cell.nodes.trajectory_generator:main',
    'setup_planner = cleaning_cell.nodes.setup_planner:main',
    'cell_manager = cleaning_cell.nodes.cell_manager:main',
    'kuka_bridge = cleaning_cell.nodes.kuka_bridge:main',
    'fake_lbr = cleaning_cell.tools.fake_lbr:main',
    'fake_camera = cleaning_cell.tools.fake_camera:main',
]
TOOLS = [
    'prepare_part = cleaning_cell.tools.prepare_part:main',
    'plan_parts = cleaning_cell.tools.plan_parts:main',
    'job_client = cleaning_cell.tools.job_client:main',
    'learn_parameters = cleaning_cell.tools.learn_parameters:main',
    'record_job = cleaning_cell.tools.recorder:main',
    'cell_inspect = cleaning_cell.tools.cell_inspect:main',
    'report_html = cleaning_cell.report_html:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    package_data={package_name: ['data/*.urdf', 'data/*.yaml', 'data/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.rviz')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cleaning_cell developers',
    maintainer_email='cleaning-cell@example.com',
    description='Closed-loop bimanual robotic cleaning cell (ROS 2 Jazzy, Python).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={'console_scripts': NODES + TOOLS},
)
