"""ament_python package vla_biped (also installable with plain pip)."""
import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'vla_biped'
HERE = os.path.dirname(os.path.abspath(__file__))


def files(pattern):
    """Files (not directories) matching ``pattern`` relative to this file, sorted.

    Paths stay relative (setuptools rejects absolute data_files); a missing or
    empty directory simply yields an empty list, so it works before files exist.
    """
    return sorted(
        os.path.relpath(p, HERE)
        for p in glob(os.path.join(HERE, pattern))
        if os.path.isfile(p)
    )


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', files('config/*.yaml')),
        ('share/' + package_name + '/launch', files('launch/*.launch.py')),
        ('share/' + package_name + '/urdf', files('urdf/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='vla_biped maintainers',
    maintainer_email='maintainers@example.com',
    description='Humanoid biped simulation with visual-lifting feedback and swinging feedforward',
    license='BSD-3-Clause',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'biped = vla_biped.cli:main',
            'plant = vla_biped.nodes.plant_node:main',
            'vision = vla_biped.nodes.vision_node:main',
            'controller = vla_biped.nodes.controller_node:main',
            'recorder = vla_biped.nodes.recorder_node:main',
        ],
    },
)
