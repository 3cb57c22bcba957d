"""What `sim` and `demo` make besides running the nodes, without starting any: the video and
the router plot from a shipped bag, bag folders named only by ids of the episode grammar, and
`demo --out` refusing a folder it did not make.  (The runs themselves, over DDS:
tests/integration/test_sim_bringup.py.)"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import REPO


def test_demo_video_and_router_plot_from_a_shipped_bag(tmp_path):
    """What `make demo` leaves besides the bag, made from bags/single."""
    import cv2

    from uesf_bringup.episode_trace import found_time, plot_router_weights, trace_from_bag, write_video
    bag = REPO / "bags" / "single"
    tr = trace_from_bag(bag)
    assert tr.start["episode_id"] == "test-single-0000" and tr.end["event"] == "end"
    assert len(tr.frames) == len(tr.robot) > 0 and len(tr.router) > 0
    video = write_video(tr, tmp_path / "episode.mp4")
    cap = cv2.VideoCapture(str(video))
    n, shape = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n, shape = n + 1, frame.shape
    assert n == len(tr.frames)
    assert shape[1] > shape[0]                      # camera beside the map
    png = plot_router_weights(tr, tmp_path / "router.png")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100
    assert (found_time(tr) is None) == (not tr.end["metrics"]["found"])


# ------------------------------------------------------------- paths from inputs
def _episode_bag(path: Path, episode_id: str) -> Path:
    """A closed bag as the recorder leaves it: its start event names the episode."""
    import json as _json

    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from uesf_bringup.bags import BagSink, QosSpec
    sink = BagSink(path, split_on_episode=True)
    sink.add_topic("/uesf/episode", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    ev = {"event": "start", "episode_id": episode_id}
    sink.put("/uesf/episode", 1, serialize_message(String(data=_json.dumps(ev))))
    assert sink.close().written == 1
    return path / "episode_000"


@pytest.mark.parametrize("eid", ["../escaped", "ABSOLUTE", "a/b", "..",
                                 "test-single-0001/../../x", "test-single-0001\n"])
def test_sim_names_bags_only_with_ids_of_the_grammar(tmp_path, eid):
    """The id in /uesf/episode comes from whoever publishes it: it never leaves the folder."""
    from uesf_bringup.sim import _name_bags
    outside = tmp_path / "outside" / "escaped"
    eid = str(outside) if eid == "ABSOLUTE" else eid     # an absolute path elsewhere
    folder = tmp_path / "bags"
    bag = _episode_bag(folder, eid)
    lines: list[str] = []
    assert _name_bags(folder, lines.append) == []
    assert bag.is_dir() and sorted(p.name for p in folder.iterdir()) == ["episode_000"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bags"] and not outside.exists()
    assert any("is not SPLIT-SETTING-INDEX" in ln for ln in lines), lines
    good = tmp_path / "good"
    _episode_bag(good, "test-single-0001")
    _name_bags(good, lines.append)
    assert sorted(p.name for p in good.iterdir()) == ["test-single-0001"]


def test_demo_refuses_a_folder_it_did_not_make(tmp_path):
    from uesf_bringup.demo import _clear_demo_out
    mine = tmp_path / "work"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    (mine / "bags").mkdir()
    res = subprocess.run([sys.executable, "-c", "import sys; from uesf_bringup.demo import main; "
                          f"sys.exit(main(['--out', {str(mine)!r}]))"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "was not made by demo" in err[0] and "thesis.tex" in err[0], err
    assert (mine / "thesis.tex").read_text() == "years of work" and (mine / "bags").is_dir()
    # A previous demo's folder is cleared (only its own outputs), a new one is made.
    old = tmp_path / "old_demo"
    (old / "bags" / "test-single-0000").mkdir(parents=True)
    (old / "episode.mp4").write_bytes(b"x")
    _clear_demo_out(old)
    assert old.is_dir() and list(old.iterdir()) == []
    _clear_demo_out(tmp_path / "new" / "demo")
    assert (tmp_path / "new" / "demo").is_dir()
