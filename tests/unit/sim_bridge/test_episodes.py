"""Episodes: ids, seeds, JSON, constraints (real apartments and the real MuJoCo world)."""
from __future__ import annotations

import json
import math

import pytest

from uesf_sim_bridge.cli import make_episodes
from uesf_sim_bridge.task import episodes as ep
from uesf_sim_bridge.task.episodes import EpisodeError, EpisodeSpec


# ----------------------------------------------------------------- pure parts
def test_episode_ids_round_trip_and_bad_ids_are_named():
    assert ep.episode_id("test", "single", 42) == "test-single-0042"
    assert ep.parse_episode_id("test-multi-0499") == ("test", "multi", 499)
    for bad in ("test-single", "dev-single-0001", "test-solo-0001", "test-single-x"):
        with pytest.raises(EpisodeError, match="bad episode id"):
            ep.parse_episode_id(bad)


def test_scene_seed_ranges_are_disjoint_and_cover_each_split():
    seen = {}
    for split in ep.SPLITS:
        first, count = ep.SCENE_SEEDS[split]
        seeds = {ep.scene_seed_for(split, i, a) for i in range(2 * count) for a in range(3)}
        assert all(ep.split_of_scene(s) == split for s in seeds)
        seen[split] = seeds
    assert not (seen["train"] & seen["val"]) and not (seen["train"] & seen["test"])
    assert not (seen["val"] & seen["test"])
    assert ep.episode_seed("test", "single", 1) != ep.episode_seed("test", "multi", 1)
    assert ep.episode_seed("test", "single", 1) == ep.episode_seed("test", "single", 1)


def test_routes_cross_and_out_of_view_geometry():
    assert ep.routes_cross([[0, 0], [4, 0]], [[2, -2], [2, 2]])
    assert not ep.routes_cross([[0, 0], [4, 0]], [[0, 1], [4, 1]])
    # Target 3 m straight ahead, visible: in view.  Behind: out of view.  Wall: out of view.
    assert not ep.target_out_of_view((0, 0, 0), (3, 0), True)
    assert ep.target_out_of_view((0, 0, math.pi), (3, 0), True)
    assert ep.target_out_of_view((0, 0, 0), (3, 0), False)
    # 46 deg off the heading is inside the margin (the torso is wide): still counts as in view.
    assert not ep.target_out_of_view((0, 0, 0), (3 * math.cos(0.80), 3 * math.sin(0.80)), True)


def test_attribute_rule_helpers():
    t = {"gender": "man", "top_color": "red", "hat": "cap", "glasses": True}
    d = {"gender": "man", "top_color": "blue", "hat": "cap", "glasses": False}
    named = ["gender", "top_color", "hat"]
    assert ep.differs_in(d, t, named) == ["top_color"]
    assert ep.shared_in(d, t, named) == ["gender", "hat"]


# ----------------------------------------------------------------- generated episodes
@pytest.fixture(scope="module")
def singles():
    return ep.episode_list("test", "single", 3)


@pytest.fixture(scope="module")
def multis():
    return ep.episode_list("test", "multi", 4)


def test_generation_is_deterministic_and_json_round_trips(singles):
    again = ep.generate_episode("test", "single", 1)
    assert again.to_json() == singles[1].to_json()
    for s in singles:
        back = EpisodeSpec.from_json(s.to_json())
        assert back == s and back.digest() == s.digest()
        d = json.loads(s.to_json())
        assert d["version"] == ep.EPISODE_VERSION and d["episode_id"] == s.episode_id
    assert len({s.digest() for s in singles}) == len(singles)
    assert ep.spec_from_id(singles[2].episode_id) == singles[2]


def test_bad_spec_json_is_rejected_with_a_reason(singles):
    d = json.loads(singles[0].to_json())
    with pytest.raises(EpisodeError, match="version"):
        EpisodeSpec.from_dict({**d, "version": 999})
    with pytest.raises(EpisodeError, match="misses"):
        EpisodeSpec.from_dict({k: v for k, v in d.items() if k != "people"})
    with pytest.raises(EpisodeError, match="not valid JSON"):
        EpisodeSpec.from_json("{oops")


def test_splits_use_their_own_scenes():
    s = ep.generate_episode("train", "single", 0)
    v = ep.generate_episode("val", "single", 0)
    t = ep.generate_episode("test", "single", 0)
    assert [ep.split_of_scene(x.scene_seed) for x in (s, v, t)] == ["train", "val", "test"]
    assert "train" in s.episode_id


def test_single_episodes_hold_the_start_constraints_in_the_real_world(singles):
    for s in singles:
        world = ep.build_world(s, image_size=(32, 32))
        assert ep.check_episode(s, world) == [], s.episode_id
        # the world places everyone where the spec says
        rx, ry, _ = world.robot_pose()
        assert math.dist((rx, ry), s.robot_start[:2]) < 0.05
        assert len(world.people_poses()) == 1
        assert s.instruction and s.description in s.instruction.lower()


def test_multi_episodes_follow_the_distractor_rules(multis):
    for s in multis:
        assert ep.DISTRACTORS_MIN <= s.n_distractors <= ep.DISTRACTORS_MAX
        t = s.people[0].attributes
        shared = []
        for p in s.people[1:]:
            assert ep.differs_in(p.attributes, t, s.named_attributes), s.episode_id
            assert ep.routes_cross(p.route, s.people[0].route), s.episode_id
            shared.append(len(ep.shared_in(p.attributes, t, s.named_attributes)))
        if s.n_distractors >= ep.HARD_DISTRACTOR_FROM:
            assert max(shared) >= ep.HARD_SHARED_MIN
        assert ep.check_episode(s) == []
    world = ep.build_world(multis[0], image_size=(32, 32))
    assert ep.check_episode(multis[0], world) == []
    assert len(world.people_poses()) == len(multis[0].people)


def test_make_episodes_cli_writes_jsonl(tmp_path, capsys):
    out = tmp_path / "eps.jsonl"
    assert make_episodes.main(["--split", "val", "--setting", "single", "--n", "2", "--out", str(out)]) == 0
    specs = ep.read_jsonl(out)
    assert [s.episode_id for s in specs] == ["val-single-0000", "val-single-0001"]
    assert "list digest" in capsys.readouterr().out


def test_published_test_list_is_reproduced():
    m = ep.load_manifest()
    assert m["version"] == ep.EPISODE_VERSION and m["n"] == ep.PUBLISHED_N
    for setting in ep.SETTINGS:
        ids = m["lists"][setting]["episodes"]
        assert len(ids) == ep.PUBLISHED_N
        for index in (0, ep.PUBLISHED_N - 1):
            spec = ep.generate_episode("test", setting, index)
            assert ids[spec.episode_id] == spec.digest(), (
                f"{spec.episode_id} changed: bump EPISODE_VERSION and run "
                "`ros2 run uesf_sim_bridge make_episodes --publish`")


# ------------------------------------------------- episode files validated at load
@pytest.fixture(scope="module")
def good_multi():
    return ep.generate_episode("test", "multi", 3).to_dict()


def _set(d: dict, path: tuple, value) -> dict:
    d = json.loads(json.dumps(d))
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return d


@pytest.mark.parametrize("path,value,words", [
    (("robot_start", 0), float("nan"), "robot_start"),
    (("robot_start",), [1e6, 1e6, 0.0], "robot_start (1e+06, 1e+06) is not inside a room"),
    (("robot_start",), [1.0, 2.0], "robot_start"),
    (("scene_seed",), -5, "scene_seed"),
    (("seed",), -1, "seed"),
    (("seed",), 1.5, "seed"),
    (("index",), True, "index"),
    (("people", 1, "route", 1, 0), float("nan"), "people[1] route point 1"),
    (("people", 0, "route", 2), [1e6, 0.0], "people[0] route point 2"),
    (("people", 0, "route", 0), [1e6, 0.0], "people[0] starts at"),
    (("people", 1, "attributes", "wings"), "yes", "people[1] attributes: unknown fields ['wings']"),
    (("people", 1, "attributes", "top_color"), "ultraviolet", "people[1] attributes"),
    (("people", 0, "speed"), float("inf"), "people[0] speed"),
    (("people", 0, "pause_seed"), -3, "people[0] pause_seed"),
    (("people", 0, "hat_size"), 3, "people[0] fields: unknown ['hat_size']"),
    (("people",), [], "people"),
    (("named_attributes",), ["gender", "tail"], "named_attributes"),
    (("target_room",), "dungeon", "target_room"),
    (("instruction",), 42, "instruction"),
    (("episode_id",), "../../etc/x", "episode_id"),
])
def test_a_bad_episode_file_is_refused_at_load_with_line_and_field(tmp_path, good_multi, path,
                                                                   value, words):
    """What the bridge loads at start-up: every field checked, the line and field named."""
    from uesf_sim_bridge.ros.bridge_core import EpisodeSelectionError, load_episode_file
    f = tmp_path / "eps.jsonl"
    f.write_text(json.dumps(good_multi) + "\n" + json.dumps(_set(good_multi, path, value)) + "\n")
    with pytest.raises(EpisodeSelectionError) as exc:
        load_episode_file(f)
    msg = str(exc.value)
    assert "line 2" in msg and words in msg and "\n" not in msg, msg
    # The same file without the bad line loads, and its episode builds and runs.
    f.write_text(json.dumps(good_multi) + "\n")
    (spec,) = load_episode_file(f)
    world = ep.build_world(spec, image_size=(32, 32))
    try:
        world.step(0.0, 0.0)
    finally:
        world.close()
