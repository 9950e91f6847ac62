"""ament_python build: the runtime's modules, no executables of its own."""

from setuptools import find_packages, setup

PACKAGE = 'delfly_runtime'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='delfly-ssl developers',
    maintainer_email='dev@delfly-ssl.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='MIT',
    tests_require=['pytest'],
)
