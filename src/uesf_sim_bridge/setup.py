from setuptools import find_packages, setup

package_name = "uesf_sim_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UESF maintainers",
    maintainer_email="uesf-maintainers@example.com",
    description="MuJoCo UESF world, episodes, expert, metrics, bench and the ROS 2 bridge node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "bridge = uesf_sim_bridge.ros.bridge_node:main",
            "bench = uesf_sim_bridge.cli.bench:main",
            "gen_data = uesf_sim_bridge.cli.gen_data:main",
            "draw_apartment = uesf_sim_bridge.cli.draw_apartment:main",
            "make_episodes = uesf_sim_bridge.cli.make_episodes:main",
        ],
    },
)
