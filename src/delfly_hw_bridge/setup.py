"""ament_python build: scripts into lib/<package>, config into share/<package>."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'delfly_hw_bridge'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml') + glob('config/*.json')),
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
            'mavlink_bridge_node = delfly_hw_bridge.bridge_node:main',
        ],
    },
)
