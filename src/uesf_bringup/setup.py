from glob import glob

from setuptools import find_packages, setup

package_name = "uesf_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        # The minimal `ros2` (run only) for machines without ros2cli; it hands
        # over to a real ros2 wherever one is installed.  See bin/ros2.
        ("bin", ["bin/ros2"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UESF maintainers",
    maintainer_email="uesf-maintainers@example.com",
    description="Configs, launch files, recording, replay and orchestration for UESF.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "camera_clip = uesf_bringup.camera_clip:main",
            "record = uesf_bringup.bags.record:main",
            "replay = uesf_bringup.bags.replay:main",
            "replay_check = uesf_bringup.bags.replay_check:main",
            "bag_recover = uesf_bringup.bags.bag_recover:main",
            "sim = uesf_bringup.sim:main",
            "demo = uesf_bringup.demo:main",
        ],
    },
)
