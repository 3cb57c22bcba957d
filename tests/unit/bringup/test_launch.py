"""Launch files: always byte-compiled (so they do not rot here, where the launch
package is not installable); loaded and inspected only where launch_ros exists."""
from __future__ import annotations

import importlib.util
import py_compile

import pytest

from helpers import REPO

LAUNCH_DIR = REPO / "src" / "uesf_bringup" / "launch"
CONFIG_DIR = LAUNCH_DIR.parent / "config"
LAUNCH_FILES = ["sim.launch.py", "robot.launch.py"]


@pytest.mark.parametrize("name", LAUNCH_FILES)
def test_launch_file_compiles(name, tmp_path):
    py_compile.compile(str(LAUNCH_DIR / name), cfile=str(tmp_path / "x.pyc"), doraise=True)
    text = (LAUNCH_DIR / name).read_text()
    assert "def generate_launch_description" in text
    # Every config file a launch file names ships in config/.
    for yaml_name in ("bridge.yaml", "policy.yaml", "record.yaml", "robot.yaml",
                      "collision_monitor.yaml"):
        if f'"{yaml_name}"' in text:
            assert (CONFIG_DIR / yaml_name).exists(), yaml_name


def test_config_files_are_ros_params_files():
    import yaml
    for f in sorted(CONFIG_DIR.glob("*.yaml")):
        data = yaml.safe_load(f.read_text())
        assert isinstance(data, dict) and len(data) == 1, f
        (node, body), = data.items()
        assert set(body) == {"ros__parameters"}, f
        assert body["ros__parameters"], f


@pytest.mark.parametrize("name", LAUNCH_FILES)
def test_launch_description_loads(name):
    if importlib.util.find_spec("launch_ros") is None or importlib.util.find_spec("launch") is None:
        pytest.skip("launch / launch_ros are not installed here (not on PyPI); "
                    "the files are only byte-compiled")
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), LAUNCH_DIR / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    from launch_ros.actions import Node
    nodes = [e for e in ld.entities if isinstance(e, Node)]
    # sim: recorder, monitor, policy (direct or remapped for safety:=true), bridge;
    # robot: policy (direct or remapped), our monitor, Nav2's and its lifecycle manager
    expected = {"sim.launch.py": 5, "robot.launch.py": 5}[name]
    assert len(nodes) == expected
