from setuptools import find_packages, setup

package_name = 'robot_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='harmonic_nav developers',
    maintainer_email='dev@harmonic-nav.invalid',
    description='Unit-mass point robot with bounded acceleration, swept collision and the simulator node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['sim_node = robot_sim.sim_node:main'],
    },
)
