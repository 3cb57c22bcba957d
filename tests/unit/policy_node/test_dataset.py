"""Expert dataset: frame codec, windows (the runtime's padding), batching that encodes each frame once."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uesf_policy_node.training import dataset as ds


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo), at most 45 seek + 40 follow steps."""
    from uesf_sim_bridge.cli.gen_data import main
    out = tmp_path_factory.mktemp("ds") / "d"
    assert main(["--split", "val", "--setting", "multi", "--episodes", "1", "--out", str(out), "--no-progress",
                 "--seek-budget", "45", "--follow-steps", "40"]) == 0
    return out


def test_window_indices_repeat_the_first_frame():
    assert ds.window_indices(0, 32).tolist() == [0] * 32
    assert ds.window_indices(5, 32).tolist() == [0] * 27 + [1, 2, 3, 4, 5]
    assert ds.window_indices(31, 32).tolist() == list(range(32))
    assert ds.window_indices(40, 32).tolist() == list(range(9, 41))
    # history stride s: every s-th frame back from t, frame 0 before the start
    assert ds.window_indices(5, 4, stride=3).tolist() == [0, 0, 2, 5]
    assert ds.window_indices(130, 32, stride=4).tolist() == list(range(6, 131, 4))
    with pytest.raises(ValueError):
        ds.window_indices(-1)


def test_png_round_trip_is_exact_and_jpeg_close():
    rng = np.random.default_rng(0)
    frames = np.repeat(rng.integers(0, 255, (3, 16, 16, 3), dtype=np.uint8), 4, axis=1).repeat(4, axis=2)
    data, offsets = ds.encode_frames(frames, "png")
    assert offsets[0] == 0 and offsets[-1] == data.size and len(offsets) == 4
    for i in range(3):
        np.testing.assert_array_equal(ds.decode_frame(data, offsets, i), frames[i])
    solid = np.zeros((3, 32, 32, 3), np.uint8)
    for i in range(3):
        solid[i, ..., i] = 200  # red, green, blue
    data, offsets = ds.encode_frames(solid, "jpeg", 95)
    for i in range(3):
        err = np.abs(ds.decode_frame(data, offsets, i).astype(int) - solid[i]).max()
        assert err < 8  # lossy, but the same colour in the same channel order
    with pytest.raises(ValueError):
        ds.encode_frames(frames[..., 0])


def test_sampler_covers_each_sample_once_per_epoch_and_shards():
    lengths = [37, 5, 60]
    s = ds.ChunkBatchSampler(lengths, batch_size=8, chunk_len=4, stride=2, seed=3)
    epoch0 = s.epoch(0)
    flat = [x for b in epoch0 for x in b]
    assert len(flat) == len(set(flat)) == (sum(lengths) // 8) * 8 == len(s) * 8
    assert all(len(b) == 8 for b in epoch0)
    assert s.epoch(0) == epoch0 and s.epoch(1) != epoch0  # seeded by (seed, epoch)
    # Chunks: up to chunk_len windows of one episode, `stride` steps apart; an epoch is
    # whole chunks one after another (cut only at its end).
    chunks = s.chunks()
    assert max(len(c) for c in chunks) == 4
    for c in chunks:
        assert len({ep for ep, _ in c}) == 1 and all(b[1] - a[1] == 2 for a, b in zip(c, c[1:]))
    by_start = {c[0]: c for c in chunks}
    i = 0
    while i < len(flat):
        c = by_start[flat[i]]
        assert flat[i:i + len(c)] == c[:len(flat) - i]
        i += len(c)
    ranks = [ds.ChunkBatchSampler(lengths, 8, 4, 2, seed=3, rank=r, world_size=2).epoch(0) for r in (0, 1)]
    assert len(ranks[0]) == len(ranks[1])
    a = {x for b in ranks[0] for x in b}
    b = {x for b in ranks[1] for x in b}
    assert not a & b
    with pytest.raises(ValueError, match="cannot fill"):
        ds.ChunkBatchSampler([3], batch_size=8)


def test_sampler_repeats_weight_episodes_per_epoch():
    lengths = [20, 12, 30]
    s = ds.ChunkBatchSampler(lengths, batch_size=4, chunk_len=3, stride=2, seed=1, repeats=[1, 3, 1])
    flat = [x for b in s.epoch(0) for x in b]
    assert len(s) == (20 + 3 * 12 + 30) // 4 and len(flat) == len(s) * 4
    counts = {}
    for x in flat:
        counts[x] = counts.get(x, 0) + 1
    # 86 windows = 21 batches + 2 cut from the stream's end: a window of episode 1 is in the
    # epoch three times (twice if one copy was cut), every other window once
    assert sorted({counts[x] for x in counts if x[0] == 1}) in ([3], [2, 3])
    assert {counts[x] for x in counts if x[0] != 1} == {1}
    assert ds.ChunkBatchSampler(lengths, 4, 3, 2, seed=1, repeats=None).epoch(0) == \
        ds.ChunkBatchSampler(lengths, 4, 3, 2, seed=1, repeats=[1, 1, 1]).epoch(0)
    with pytest.raises(ValueError, match="one each"):
        ds.ChunkBatchSampler(lengths, 4, repeats=[1, 2])
    with pytest.raises(ValueError, match="whole numbers"):
        ds.ChunkBatchSampler(lengths, 4, repeats=[1, 0, 1])


def test_sampler_step_repeats_weight_single_windows():
    """--hidden-repeat's weights: a lone window (chunk_len 1) with factor k appears k times per epoch,
    a chunk as often as its most repeated step, and every other window once."""
    lengths = [10, 8]
    steps = [[1] * 10, [1] * 8]
    steps[0][4] = steps[1][7] = 3
    lone = ds.ChunkBatchSampler(lengths, batch_size=1, chunk_len=1, stride=1, seed=0, step_repeats=steps)
    flat = [x for b in lone.epoch(0) for x in b]
    assert len(flat) == 18 + 2 + 2 and flat.count((0, 4)) == 3 and flat.count((1, 7)) == 3
    assert all(flat.count(x) == 1 for x in flat if x not in ((0, 4), (1, 7)))
    chunked = ds.ChunkBatchSampler(lengths, batch_size=1, chunk_len=5, stride=1, seed=0, step_repeats=steps)
    flat = [x for b in chunked.epoch(0) for x in b]
    assert flat.count((0, 0)) == 3 and flat.count((0, 5)) == 1 and flat.count((1, 5)) == 3
    with pytest.raises(ValueError, match="one whole number per step"):
        ds.ChunkBatchSampler(lengths, 1, step_repeats=[[1] * 10, [1] * 7])


def test_batch_frames_encodes_each_frame_once(episode_dir):
    dset = ds.ExpertDataset([episode_dir])
    samples = [(0, t) for t in range(10, 21)]  # 11 consecutive windows
    frames, index = ds.batch_frames(dset, samples)
    assert index.shape == (11, 32)
    assert len(frames) == 21  # frames 0..20, each once (windows padded with frame 0)
    for b, (_, t) in enumerate(samples):
        window = frames[index[b]]
        np.testing.assert_array_equal(window, dset.sample(0, t)["frames"])
    assert ds.encoding_saving(len(frames), 11) > 16


def test_training_windows_match_the_runtime(episode_dir):
    """The trainer's batch path (unique frames encoded once, gathered, padded, masked text) gives the
    waypoints PolicyRuntime gives when it is fed the same episode frame by frame."""
    from uesf_policy_node.runtime import PolicyRuntime
    from uesf_policy_node.training.batches import BatchMaker
    rt = PolicyRuntime.from_checkpoint(None)
    dset = ds.ExpertDataset([episode_dir])
    e = dset.episodes[0]
    checks = [0, 5, 31, len(e) - 1]
    assert len(e) > 32, "episode too short for a sliding window"
    rt.reset(e.instruction)
    expected = {}
    for t in range(max(checks) + 1):
        res = rt.step(e.frame(t))
        if t in checks:
            expected[t] = res.waypoints
    maker = BatchMaker(dset, rt.tokenizer, rt.config, "cpu")
    batch, n_frames = maker([(0, t) for t in checks])
    assert n_frames < len(checks) * 32
    model = rt.model
    with torch.no_grad():
        fine, coarse = model.encode_frames(batch["dino"], batch["siglip"])
        f, c = model.window_tokens(fine, coarse, batch["frame_index"])
        out = model.forward_tokens(f, c, batch["input_ids"], batch["attention_mask"])
        got = model.metric_waypoints(out["waypoints"]).numpy()
    for i, t in enumerate(checks):
        np.testing.assert_allclose(got[i], expected[t], atol=2e-5, err_msg=f"window at t={t}")


def test_missing_or_foreign_data_is_refused(tmp_path, episode_dir):
    with pytest.raises(ds.DatasetError, match="gen_data"):
        ds.ExpertDataset([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ds.DatasetError, match="no complete episode"):
        ds.ExpertDataset([tmp_path / "empty"])
    meta = next((episode_dir / "episodes").glob("*.json"))
    entry = json.loads(meta.read_text())
    bad = tmp_path / "old" / "episodes"
    bad.mkdir(parents=True)
    # A good episode file under an index entry of another format version: the version refuses it.
    (bad / "x.json").write_text(json.dumps({**entry, "format_version": 99}))
    (bad / "x.npz").write_bytes(meta.with_suffix(".npz").read_bytes())
    with pytest.raises(ds.DatasetError, match="regenerate"):
        ds.ExpertDataset([tmp_path / "old"])


def test_outcomes_keep_the_episodes_that_ended_so(episode_dir):
    """train --outcomes: the teacher's episodes by their recorded outcome (the names gen_data writes)."""
    from uesf_sim_bridge.task import metrics
    recorded = {getattr(metrics, n) for n in dir(metrics) if n.startswith("OUTCOME_")} - {metrics.OUTCOME_RUNNING}
    assert set(ds.EPISODE_OUTCOMES) == recorded
    outcome = json.loads(next((episode_dir / "episodes").glob("*.json")).read_text())["outcome"]
    kept = ds.ExpertDataset([episode_dir], outcomes=[outcome, "lost"])
    assert len(kept.episodes) == 1 and kept.summary()["dropped_episodes"] == 0
    assert "outcomes" not in ds.ExpertDataset([episode_dir]).summary()
    other = next(o for o in ds.EPISODE_OUTCOMES if o != outcome)
    with pytest.raises(ds.DatasetError, match=f"none of its 1 episodes ended in {other}"):
        ds.ExpertDataset([episode_dir], outcomes=[other])
    with pytest.raises(ValueError, match="give one or more of"):
        ds.ExpertDataset([episode_dir], outcomes=["won"])


def test_an_empty_episode_file_is_a_dataset_error_naming_it(tmp_path, episode_dir):
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(episode_dir, copy)
    npz = next((copy / "episodes").glob("*.npz"))
    npz.write_bytes(b"")
    with pytest.raises(ds.DatasetError, match=npz.name):
        ds.ExpertDataset([copy])


@pytest.mark.filterwarnings("ignore:Mean of empty slice:RuntimeWarning")  # entries no window of a stage has
def test_waypoint_baselines_match_a_direct_computation(episode_dir):
    d = ds.ExpertDataset([episode_dir])
    e = d.episodes[0]
    scale = (1.5, 1.1, 2.5)
    samples = [(0, t) for t in range(len(e))]
    from uesf_policy_node.training.batches import waypoint_baselines
    got = waypoint_baselines(d, d, samples, scale)
    w = e.waypoints / np.asarray(scale)                       # (T, M, 3), NaN where invalid
    m = e.waypoint_mask.astype(bool)
    mean = np.nanmean(np.where(m[..., None], w, np.nan), axis=0)        # (M, 3)
    by_stage = {z: np.nanmean(np.where((m & (e.stages == z)[:, None])[..., None], w, np.nan), axis=0)
                for z in (0, 1)}
    ts = np.array([t for _, t in samples])
    for name, pred in (("mean", mean[None].repeat(len(ts), 0)),
                       ("stage_mean", np.stack([by_stage[int(e.stages[t])] for t in ts]))):
        diff = np.where(m[ts][..., None], pred - np.nan_to_num(w[ts]), 0.0)
        assert got[name] == pytest.approx(float((diff ** 2).sum() / (3 * m[ts].sum())), rel=1e-9)
    assert got["stage_mean"] <= got["mean"] + 1e-12   # on its own training data the stage never hurts


def _corrupt_copy(tmp_path, episode_dir, name):
    import shutil
    copy = tmp_path / name
    shutil.copytree(episode_dir, copy)
    npz = next((copy / "episodes").glob("*.npz"))
    return copy, npz, npz.with_suffix(".json")


def _rewrite_npz(npz, **changes):
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    with open(npz, "wb") as fh:
        np.savez(fh, **arrays)
    return arrays


@pytest.mark.parametrize("fault", ["truncated", "bit_flipped", "offsets", "stage_7", "nan_pose", "frame_bytes",
                                   "entry_list", "entry_path", "entry_other_id"])
def test_every_bad_episode_file_is_one_dataset_error_at_load(tmp_path, episode_dir, fault):
    """Each corruption is refused when the dataset is opened (before any training step), with a
    DatasetError naming the file, never a BadZipFile / cv2.error / AttributeError later."""
    import json
    copy, npz, meta = _corrupt_copy(tmp_path, episode_dir, fault)
    data = npz.read_bytes()
    if fault == "truncated":
        npz.write_bytes(data[: len(data) // 2])
    elif fault == "bit_flipped":
        pos = len(data) // 2                            # inside an array: its zip CRC no longer matches
        npz.write_bytes(data[:pos] + bytes([data[pos] ^ 0xFF]) + data[pos + 1:])
    elif fault == "offsets":
        with np.load(npz) as z:
            off = z["frame_offsets"].copy()
        off[3] = off[5]
        _rewrite_npz(npz, frame_offsets=off)
    elif fault == "stage_7":
        with np.load(npz) as z:
            st = z["stages"].copy()
        st[2] = 7
        _rewrite_npz(npz, stages=st)
    elif fault == "nan_pose":
        with np.load(npz) as z:
            poses = z["poses"].copy()
        poses[1, 0] = np.nan
        _rewrite_npz(npz, poses=poses)
    elif fault == "frame_bytes":
        with np.load(npz) as z:
            fd = z["frame_data"].copy()
        fd[:] = 7                                       # offsets fine, no frame decodes
        _rewrite_npz(npz, frame_data=fd)
    elif fault == "entry_list":
        meta.write_text(json.dumps([1, 2, 3]))
    elif fault == "entry_path":
        entry = json.loads(meta.read_text())
        entry["episode_id"] = "../../x"
        meta.write_text(json.dumps(entry))
    elif fault == "entry_other_id":
        entry = json.loads(meta.read_text())
        entry["episode_id"] = "train-single-9999"
        meta.write_text(json.dumps(entry))
    with pytest.raises(ds.DatasetError) as err:
        ds.ExpertDataset([copy])
    msg = str(err.value)
    assert "\n" not in msg and (npz.name in msg or meta.name in msg or "episode id" in msg), msg


def test_memory_labels_are_the_last_seen_target_in_the_robot_frame_now():
    """The memory head's labels: where the camera last showed the target, carried through the robot's
    motion (a pure turn and a drive), invalid before the first sighting and beyond the window's span."""
    import math
    from types import SimpleNamespace

    from uesf_policy_node.model.presets import make_config
    from uesf_policy_node.training.batches import NEVER_SEEN, last_seen, memory_targets

    # steps: 0 hidden (never seen), 1 seen 2 m ahead, 2 hidden after a 90 deg left turn,
    # 3 hidden after driving 1 m along the new heading (the point is now behind-right)
    poses = np.array([[0, 0, 0], [0, 0, 0], [0, 0, math.pi / 2], [0, 1, math.pi / 2], [0, 1, math.pi / 2]], float)
    labels = {"target_visible": np.array([False, True, False, False]),
              "target_bearing": np.array([1.0, 0.0, 2.0, 2.0], np.float32),   # hidden rows: ignored
              "target_distance": np.array([9.0, 2.0, 9.0, 9.0], np.float32)}
    episode = SimpleNamespace(poses=poses, labels=labels)
    bear, dist, age = last_seen(episode)
    assert age.tolist() == [NEVER_SEEN, 0, 1, 2]
    np.testing.assert_allclose(bear[1:], [0.0, -math.pi / 2, math.atan2(-2, -1)], atol=1e-9)
    np.testing.assert_allclose(dist[1:], [2.0, 2.0, math.sqrt(5)], atol=1e-9)
    assert last_seen(episode) is last_seen(episode)          # computed once per episode

    cfg = make_config("tiny", memory_bins=8)   # 45 deg sectors, sector 0 centred ahead, counter-clockwise
    m = memory_targets([episode], [(0, t) for t in range(4)], cfg, [31, 31, 31, 31])
    # ahead -> 0; -90 deg -> 6; -117 deg -> 5 (225 +- 22.5 deg); never seen -> invalid (8)
    assert m["memory_bearing_bin"].tolist() == [8, 0, 6, 5]
    invalid_d = len(cfg.aux_distance_edges) + 1
    assert m["memory_distance_bin"].tolist() == [invalid_d, 2, 2, 2]
    # a still window (span 0) sees only the current frame; a span of 1 step forgets step 3's sighting
    m0 = memory_targets([episode], [(0, 1), (0, 2), (0, 3)], cfg, [0, 0, 1])
    assert m0["memory_bearing_bin"].tolist() == [0, 8, 8]
    with pytest.raises(ValueError, match="memory_bins"):
        make_config("tiny", memory_bins=-1)
