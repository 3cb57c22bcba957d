"""PolicyRuntime: the API other modules use, the frame cache, padding, determinism."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import REPO
from uesf_policy_node.model.checkpoint import CheckpointError
from uesf_policy_node.runtime import PolicyRuntime, StepResult

INSTRUCTION = "Find the tall woman with a brown ponytail in a red hoodie in the kitchen and follow her."


@pytest.fixture(scope="module")
def runtime() -> PolicyRuntime:
    return PolicyRuntime.from_checkpoint(None)


def _frames(n: int, seed: int = 0, shape=(96, 160, 3)) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


def test_default_checkpoint_api(runtime):
    cfg = runtime.config
    assert cfg.head == "dual-td" and cfg.preset == "tiny" and isinstance(cfg.trained, bool)
    assert cfg.window == 32 and cfg.num_waypoints == 10 and cfg.dt == pytest.approx(0.1)
    assert runtime.checkpoint_dir.is_dir() and runtime.device == "cpu"
    runtime.reset(INSTRUCTION)
    assert runtime.frames_in_window == 0
    res = runtime.step(_frames(1, shape=(480, 640, 3))[0])
    assert isinstance(res, StepResult)
    assert res.waypoints.shape == (10, 3) and res.finite
    assert res.phase in ("seek", "follow")
    p_seek, p_follow = res.router_weights
    assert p_seek + p_follow == pytest.approx(1.0, abs=1e-5)
    assert res.phase == ("seek" if p_seek >= p_follow else "follow")
    assert cfg.min_linear <= res.v <= cfg.max_linear and abs(res.omega) <= cfg.max_angular
    assert res.inference_ms > 0
    assert runtime.frames_in_window == 1


def test_window_fills_and_caps(runtime):
    runtime.reset(INSTRUCTION)
    for i, f in enumerate(_frames(35), start=1):
        runtime.step(f)
        assert runtime.frames_in_window == min(i, 32)
    runtime.reset("find the man in the office and follow him")
    assert runtime.frames_in_window == 0


def test_bad_inputs(runtime):
    with pytest.raises(ValueError):
        runtime.reset("   ")
    runtime.reset(INSTRUCTION)
    with pytest.raises(ValueError):
        runtime.step(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError):
        runtime.step(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError):
        runtime.step(np.zeros((0, 10, 3), np.uint8))
    fresh = PolicyRuntime(runtime.model, runtime.tokenizer, runtime.config)
    with pytest.raises(RuntimeError):
        fresh.step(_frames(1)[0])


def test_missing_checkpoint_raises(tmp_path):
    with pytest.raises(CheckpointError):
        PolicyRuntime.from_checkpoint(tmp_path / "nope")


def test_cached_step_equals_full_window_encoding(runtime):
    """Encoding each frame once (cache) == re-encoding the whole window each step."""
    uncached = PolicyRuntime(runtime.model, runtime.tokenizer, runtime.config, cache_frames=False)
    frames = _frames(36, seed=1)
    runtime.reset(INSTRUCTION)
    uncached.reset(INSTRUCTION)
    for i, f in enumerate(frames):
        a, b = runtime.step(f), uncached.step(f)
        if i in (0, 5, 31, 32, 35):  # padded, partly padded, full, sliding
            np.testing.assert_allclose(a.waypoints, b.waypoints, rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(a.router_weights, b.router_weights, rtol=1e-4, atol=1e-5)
            assert a.v == pytest.approx(b.v, abs=1e-4) and a.omega == pytest.approx(b.omega, abs=1e-4)


def test_padding_repeats_first_frame(runtime):
    """One frame in the window == a window of 32 copies of it, built directly through the model."""
    frame = _frames(1, seed=2)[0]
    runtime.reset(INSTRUCTION)
    res = runtime.step(frame)
    dino, siglip = runtime.preprocess([frame] * 32)
    ids = runtime._input_ids
    with torch.inference_mode():
        out = runtime.model.forward_pixels(dino[None], siglip[None], ids)
    wp = runtime.model.metric_waypoints(out["waypoints"])[0].numpy()
    np.testing.assert_allclose(res.waypoints, wp, rtol=1e-4, atol=1e-5)


def test_deterministic_and_history_matters(runtime):
    frames = _frames(10, seed=3)
    outs = []
    for _ in range(2):
        runtime.reset(INSTRUCTION)
        outs.append([runtime.step(f).waypoints for f in frames])
    np.testing.assert_array_equal(np.stack(outs[0]), np.stack(outs[1]))
    # A different history with the same current frame gives a different output.
    runtime.reset(INSTRUCTION)
    for f in _frames(9, seed=4):
        runtime.step(f)
    other = runtime.step(frames[-1]).waypoints
    assert not np.allclose(other, outs[0][-1])


def test_instruction_matters(runtime):
    frame = _frames(1, seed=5)[0]
    runtime.reset(INSTRUCTION)
    a = runtime.step(frame).waypoints
    runtime.reset("Search the bathroom for the short man with glasses and keep following him.")
    b = runtime.step(frame).waypoints
    assert not np.allclose(a, b)


def test_single_head_checkpoint_reports_unknown_phase(tmp_path):
    from uesf_policy_node.model.checkpoint import build_random_model, save_checkpoint

    model, tok = build_random_model("tiny", "single", seed=1)
    rt = PolicyRuntime.from_checkpoint(save_checkpoint(model, tok, tmp_path / "single"))
    assert rt.config.head == "single"
    rt.reset(INSTRUCTION)
    res = rt.step(_frames(1)[0])
    assert res.phase == "unknown" and res.router_weights is None and res.finite


def test_non_finite_output_gives_zero_command(runtime):
    import copy

    broken = copy.deepcopy(runtime.model)
    with torch.no_grad():
        broken.seek_head.net[5].bias.fill_(float("nan"))
    rt = PolicyRuntime(broken, runtime.tokenizer, runtime.config)
    rt.reset(INSTRUCTION)
    res = rt.step(_frames(1)[0])
    assert not res.finite and (res.v, res.omega) == (0.0, 0.0) and res.phase == "unknown"


def test_frame_views_and_sizes(runtime):
    """Strided views (a BGR->RGB flip), tiny and huge frames all work; same pixels -> same output."""
    rgb = _frames(1, seed=6, shape=(120, 200, 3))[0]
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    outs = []
    for f in (rgb, bgr[..., ::-1]):
        runtime.reset(INSTRUCTION)
        outs.append(runtime.step(f).waypoints)
    np.testing.assert_array_equal(outs[0], outs[1])
    runtime.reset(INSTRUCTION)
    for shape in ((1, 1, 3), (2000, 3000, 3), (128, 128, 3)):
        assert runtime.step(np.full(shape, 127, np.uint8)).finite


def _bag_frames_and_instruction(name: str = "single"):
    """A shipped episode bag's camera frames (as the policy node converts them) and instruction."""
    from uesf_bringup.bags import BagReader
    from uesf_bringup.bags.replay_check import image_to_rgb
    bag = REPO / "bags" / name
    if not (bag / "metadata.yaml").exists():
        pytest.fail(f"{bag} is missing: bash bags/regenerate.sh (bags/README.md)")
    with BagReader(bag) as r:
        frames = [image_to_rgb(m.decode()) for m in r.messages(["/camera/image_raw"])]
        text = [m.decode().data for m in r.messages(["/uesf/instruction"])][0]
    return frames, text


@pytest.mark.parametrize("batch", [16, 5])
def test_offline_batched_path_equals_step_on_bag_frames(runtime, batch):
    """encode_frames + steps_from_tokens (replay_check's path: vision and backbone batched, the
    last layer at the last position only) == step() frame by frame, on a real bag's frames:
    padded, partly padded, full and sliding windows (60 frames > window 32), within the
    replay_check tolerance; and the window is left as step() leaves it."""
    from uesf_bringup.bags.replay_check import DEFAULT_TOL
    frames, text = _bag_frames_and_instruction()
    assert len(frames) > runtime.config.window + batch
    runtime.reset(text)
    ref = [runtime.step(f) for f in frames]
    ref_next = runtime.step(frames[0])
    runtime.reset(text)
    tokens = runtime.encode_frames(frames, batch)
    assert len(tokens) == len(frames) and runtime.frames_in_window == 0
    got = runtime.steps_from_tokens(tokens, batch)
    assert runtime.frames_in_window == runtime.config.window
    got_next = runtime.step(frames[0])   # the per-step path continues from the batched window
    worst = 0.0
    for a, b in zip(ref + [ref_next], got + [got_next]):
        assert a.phase == b.phase and a.finite and b.finite
        worst = max(worst, abs(a.v - b.v), abs(a.omega - b.omega),
                    float(np.abs(a.waypoints - b.waypoints).max()),
                    max(abs(x - y) for x, y in zip(a.router_weights, b.router_weights)))
    assert len(got) == len(ref)
    assert worst <= DEFAULT_TOL, worst
    assert worst <= 1e-5, worst    # in fact float32 summation order only (~1e-7 here)


def test_last_position_backbone_equals_full_pass(runtime):
    """forward_tokens(last_only=True) == the full Qwen3 pass read at the last position."""
    frames, text = _bag_frames_and_instruction("multi")
    runtime.reset(text)
    fine, coarse = runtime.model.encode_frames(*runtime.preprocess(frames[:34]))
    b = 3
    fine_b = fine[-b:]                                             # (3, 64, C)
    coarse_b = torch.stack([coarse[i:i + 31] for i in range(b)])   # (3, 31, 4, C)
    ids = runtime._input_ids.expand(b, -1)
    with torch.inference_mode():
        full = runtime.model.forward_tokens(fine_b, coarse_b, ids)
        last = runtime.model.forward_tokens(fine_b, coarse_b, ids, last_only=True)
    for key in ("waypoints", "alpha", "logits"):
        torch.testing.assert_close(last[key], full[key], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(last["e_t"], full["e_t"], rtol=1e-5, atol=1e-4)
