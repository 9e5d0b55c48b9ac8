import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = 'ipin_loc_nodes'
# The node names live in one place, ipin_loc_msgs_py.topics (the sibling package's source, so
# the build needs no installed ipin_loc_msgs_py).
NODES = runpy.run_path(str(Path(__file__).resolve().parent.parent / 'ipin_loc_msgs_py'
                           / 'ipin_loc_msgs_py' / 'topics.py'))['NODES']

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ipin-loc developers',
    maintainer_email='dev@ipin-loc.invalid',
    description='ipin-loc localization nodes, core algorithms and the ipin-loc CLI.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ipin-loc = ipin_loc_nodes.cli:main',
            *(f'{name} = ipin_loc_nodes.{name}:main' for name in NODES),
        ],
    },
)
