"""The workspace: colcon sees three ament_python packages; `ros2 run` works."""
import subprocess

import pytest

PACKAGES = ("uesf_bringup", "uesf_policy_node", "uesf_sim_bridge")


def test_colcon_sees_ament_python_packages(repo_root):
    out = subprocess.run(["colcon", "list", "--base-paths", "../src"], cwd=repo_root / "ros2_ws",
                         capture_output=True, text=True, check=True).stdout
    for pkg in PACKAGES:
        line = next((row for row in out.splitlines() if row.startswith(pkg + "\t")), None)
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


def test_parallel_runs_get_different_dds_domains(tmp_path):
    """A run only takes a ROS_DOMAIN_ID no live run holds (pid % 90 could collide), and
    gets it back once the holder is gone, even by SIGKILL."""
    import fcntl
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    import conftest
    tests = Path(conftest.__file__).parent      # tests/: the suite's conftest
    locks = tmp_path / "locks"
    locks.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env["UESF_DOMAIN_LOCK_DIR"] = str(locks)
    code = ("import sys, os; sys.path.insert(0, sys.argv[1]); import conftest; "
            "print(os.environ['ROS_DOMAIN_ID'], flush=True); sys.stdin.read()")

    def run_one():
        return subprocess.Popen([sys.executable, "-c", code, str(tests)], env=env, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
    free = 217                                   # outside what pid % 90 could ever give
    held = []
    for domain in conftest.DOMAIN_IDS:           # other live runs hold all ids but one
        if domain != free:
            fh = open(locks / f"{domain}.lock", "a")
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            held.append(fh)
    first = run_one()
    assert int(first.stdout.readline()) == free
    second = run_one()                           # nothing left: one clear line
    _, err = second.communicate(timeout=60)
    assert second.returncode != 0 and "is held by another test run" in err, err
    first.send_signal(signal.SIGKILL)            # the holder dies: its id is free again
    first.wait(10)
    third = run_one()
    assert int(third.stdout.readline()) == free
    third.stdin.close()
    third.wait(10)
    for fh in held:
        fh.close()
