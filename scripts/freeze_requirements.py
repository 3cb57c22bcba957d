#!/usr/bin/env python3
"""Print pinned requirements for the current venv (run with .venv/bin/python).

`pip freeze` is not usable as-is: the ROS 2 wheels bootstrap extra
distributions (action_msgs, std_msgs, ...) that are not on PyPI under those
names. Only distributions that pip itself installed are pinned; their exact
pins pull the rest back in.
"""
import importlib.metadata as md

HEADER = """\
# Pinned from a working venv (Python 3.11, CPU). torch==2.13.0 is the CPU build on the dev/CI disk.
# setuptools stays below 80 for colcon ament_python builds. Regenerate: scripts/freeze_requirements.py"""
EXTRAS = {"ros-jazzy-rclpy": "[fastrtps]"}
LOCAL_VERSION_DROPPED = {"torch"}  # "2.13.0+cpu" -> "2.13.0": pip picks the on-disk CPU wheel


def main() -> None:
    pins = set()
    for dist in md.distributions():
        name = dist.metadata["Name"]
        if (dist.read_text("INSTALLER") or "").strip() != "pip" or name.lower() == "pip":
            continue
        version = dist.version.split("+")[0] if name in LOCAL_VERSION_DROPPED else dist.version
        pins.add(f"{name}{EXTRAS.get(name, '')}=={version}")
    print(HEADER)
    print("\n".join(sorted(pins, key=str.lower)))


if __name__ == "__main__":
    main()
