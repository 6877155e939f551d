from setuptools import find_packages, setup

package_name = 'hnav_ros'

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
    description='ROS 2 plumbing shared by the harmonic_nav nodes.',
    license='Apache-2.0',
)
