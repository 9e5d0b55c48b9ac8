from glob import glob

from setuptools import find_packages, setup

package_name = 'ipin_loc_nodes'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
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
            'imu_windower = ipin_loc_nodes.imu_windower:main',
            'deep_pdr = ipin_loc_nodes.deep_pdr:main',
            'wifi_locator = ipin_loc_nodes.wifi_locator:main',
            'kalman_fusion = ipin_loc_nodes.kalman_fusion:main',
            'projection = ipin_loc_nodes.projection:main',
        ],
    },
)
