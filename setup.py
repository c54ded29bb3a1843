"""ament_python package `tendon_actuator`: the driver, the sim twin and their tools."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'tendon_actuator'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['tendon_actuator_driver*', 'tendon_actuator_sim*']),
    package_data={
        'tendon_actuator_driver': ['py.typed', 'data/*.dbc'],
        'tendon_actuator_sim': ['py.typed', 'models/*.xml'],
    },
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/config/dashboards', glob('config/dashboards/*')),
        (f'share/{PACKAGE}/launch', glob('launch/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='tendon_actuator maintainers',
    maintainer_email='maintainers@tendon-actuator.org',
    description='Driver and simulator for proprioceptive tendon-driven actuators',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'driver = tendon_actuator_driver.main:main',
            'sim = tendon_actuator_sim.main:main',
            'demo = tendon_actuator_sim.demo:main',
            'elbow_demo = tendon_actuator_sim.elbow_demo:main',
            'reproduce = tendon_actuator_sim.reproduce:main',
            'slack_study = tendon_actuator_sim.slack_study:main',
            'recorder = tendon_actuator_driver.lab.recorder:main',
            'experiment = tendon_actuator_driver.lab.experiment:main',
            'analyze = tendon_actuator_driver.lab.analyze:main',
            'autotune = tendon_actuator_driver.lab.autotune:main',
            'identify = tendon_actuator_driver.lab.identify:main',
        ],
    },
)
