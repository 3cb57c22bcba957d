from glob import glob

from setuptools import find_packages, setup

package_name = "uesf_policy_node"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["default_checkpoint/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/default_checkpoint", glob(package_name + "/default_checkpoint/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UESF maintainers",
    maintainer_email="uesf-maintainers@example.com",
    description="SeekFollow-VLA policy, window, controller and ROS 2 node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "policy = uesf_policy_node.ros.node:main",
            "collision_monitor = uesf_policy_node.ros.collision_monitor_node:main",
            "train = uesf_policy_node.training.train:main",
            "make_default_checkpoint = uesf_policy_node.model.checkpoint:make_default_main",
        ],
    },
)
