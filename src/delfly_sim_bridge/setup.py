"""ament_python build: scripts into lib/<package>, config into share/<package>."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'delfly_sim_bridge'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml') + glob('config/*.json')),
        (f'share/{PACKAGE}/config/rooms', glob('config/rooms/*.yaml')),  # example room files
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='delfly-ssl developers',
    maintainer_email='dev@delfly-ssl.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='MIT',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_node = delfly_sim_bridge.sim_node:main',
            'replay_node = delfly_sim_bridge.replay_node:main',
            'record_node = delfly_sim_bridge.record_node:main',
            'make_sample_bag = delfly_sim_bridge.bag.sample:main',
            'repair_bag = delfly_sim_bridge.bag.repair:main',
        ],
    },
)
