"""The workspace: colcon sees three ament_python packages; `ros2 run` works."""
import subprocess

import pytest

PACKAGES = ("uesf_bringup", "uesf_policy_node", "uesf_sim_bridge")


def test_colcon_sees_ament_python_packages(repo_root):
    out = subprocess.run(["colcon", "list", "--base-paths", "../src"], cwd=repo_root / "ros2_ws",
                         capture_output=True, text=True, check=True).stdout
    for pkg in PACKAGES:
        line = next((l for l in out.splitlines() if l.startswith(pkg + "\t")), None)
        assert line is not None, out
        assert "(ros.ament_python)" in line, line


def test_package_xml_parses_with_catkin_pkg(repo_root):
    from catkin_pkg.package import parse_package
    for pkg in PACKAGES:
        p = parse_package(str(repo_root / "src" / pkg / "package.xml"))
        assert p.name == pkg
        assert p.package_format == 3
        assert any(e.tagname == "build_type" and e.content == "ament_python" for e in p.exports)


def test_ros2_shim_says_it_is_minimal(ros2_cmd):
    r = subprocess.run([ros2_cmd, "topic", "list"], capture_output=True, text=True)
    if "minimal ros2" not in r.stderr:
        pytest.skip("a real ros2 CLI is installed here; the shim handed over to it")
    assert r.returncode != 0
    assert "not the full ROS 2 CLI" in r.stderr


def test_ros2_run_unknown_package(ros2_cmd):
    r = subprocess.run([ros2_cmd, "run", "no_such_pkg_xyz", "x"], capture_output=True, text=True)
    assert r.returncode != 0
    assert "Package 'no_such_pkg_xyz' not found" in r.stderr


def test_ros2_run_unknown_executable(ros2_cmd):
    r = subprocess.run([ros2_cmd, "run", "uesf_policy_node", "no_such_exe"], capture_output=True, text=True)
    assert r.returncode != 0
    assert "No executable found" in r.stderr
