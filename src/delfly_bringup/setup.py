"""ament_python build: scripts into lib/<package>, graphs and the web page into share/<package>."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'delfly_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/graphs', glob('graphs/*.yaml')),
        # the ground-station page of the live view, built by tools/setup (tools/web)
        (f'share/{PACKAGE}/web', glob('web/*.html') + glob('web/*.js')),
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
            'view_node = delfly_bringup.view.view_node:main',
            'learn_textons = delfly_bringup.experiments.learn_textons:main',
            'fly = delfly_bringup.experiments.closed_loop:main',
            'evaluate = delfly_bringup.experiments.offline_eval:main',
            'delfly_emulator = delfly_bringup.emulator:main',
            'composed_nodes = delfly_bringup.composed_nodes:main',
        ],
    },
)
