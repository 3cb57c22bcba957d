"""Losses on hand-computed cases: masked waypoint MSE, and 10 * L_wp + CE for dual-td."""
from __future__ import annotations

import math

import pytest
import torch

from uesf_policy_node.model.modeling_seekfollow import SeekFollowVLA, masked_waypoint_mse
from uesf_policy_node.model.presets import make_config


def test_masked_mse_hand_computed():
    pred = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]])  # (1, 2, 3)
    target = torch.tensor([[[1.0, 2.0, 3.0], [9.0, 9.0, 9.0]]])
    # Only the first waypoint is valid: (1 + 4 + 9) / 3.
    assert masked_waypoint_mse(pred, target, torch.tensor([[1, 0]])).item() == pytest.approx(14 / 3)
    # All valid: (1 + 4 + 9 + 3 * 64) / 6.
    assert masked_waypoint_mse(pred, target, torch.tensor([[1, 1]])).item() == pytest.approx(206 / 6)
    # Per-entry mask (B, M, 3): only x of waypoint 0 and theta of waypoint 1: (1 + 64) / 2.
    mask = torch.tensor([[[1, 0, 0], [0, 0, 1]]], dtype=torch.bool)
    assert masked_waypoint_mse(pred, target, mask).item() == pytest.approx(65 / 2)


def test_no_valid_waypoint_gives_zero_not_nan():
    pred = torch.zeros(2, 10, 3, requires_grad=True)
    target = torch.full((2, 10, 3), float("nan"))  # invalid entries may be garbage
    loss = masked_waypoint_mse(pred, target, torch.zeros(2, 10))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.all(torch.isfinite(pred.grad)) and pred.grad.abs().sum() == 0
    # NaN in an invalid entry never leaks into a valid one's loss.
    target2 = torch.ones(1, 2, 3)
    target2[0, 1] = float("nan")
    assert masked_waypoint_mse(torch.zeros(1, 2, 3), target2, torch.tensor([[1, 0]])).item() == pytest.approx(1.0)


def _batch(model, seed=0, stage=(0, 1)):
    g = torch.Generator().manual_seed(seed)
    c = model.vision.channels
    mask = torch.ones(2, 10)
    mask[1, 6:] = 0  # episode end: the last 4 waypoints of sample 1 are invalid
    return {"fine": torch.randn(2, 64, c, generator=g), "coarse": torch.randn(2, 31, 4, c, generator=g),
            "input_ids": torch.randint(3, 1000, (2, 8), generator=g),
            "waypoints": torch.randn(2, 10, 3, generator=g) * 0.5, "waypoint_mask": mask,
            "stage": torch.tensor(stage)}


def _hand_l_wp(model, batch, out):
    scale = torch.tensor(model.config.waypoint_scale)
    target = batch["waypoints"] / scale  # metric -> tanh units
    sq, n = 0.0, 0
    for b in range(2):
        for m in range(10):
            if batch["waypoint_mask"][b, m]:
                for k in range(3):
                    sq += (out["waypoints"][b, m, k].item() - target[b, m, k].item()) ** 2
                    n += 1
    return sq / n


@pytest.mark.parametrize("head", ["single", "dual-pa", "dual-td"])
def test_model_loss_matches_hand_computation(head):
    torch.manual_seed(0)
    model = SeekFollowVLA(make_config("tiny", head)).eval()
    batch = _batch(model)
    with torch.no_grad():
        loss, logs = model(batch)
        out = model.forward_tokens(batch["fine"], batch["coarse"], batch["input_ids"])
    l_wp = _hand_l_wp(model, batch, out)
    assert logs["l_wp"] == pytest.approx(l_wp, rel=1e-5)
    if head == "dual-td":
        ce = 0.0
        for b, z in enumerate(batch["stage"].tolist()):
            g = out["logits"][b].tolist()
            ce += -(g[z] - math.log(sum(math.exp(x) for x in g)))
        ce /= 2
        assert logs["ce"] == pytest.approx(ce, rel=1e-5)
        assert loss.item() == pytest.approx(10 * l_wp + ce, rel=1e-5)
    else:
        assert "ce" not in logs
        assert loss.item() == pytest.approx(l_wp, rel=1e-5)


def test_dual_td_ce_follows_the_stage_label():
    """Flipping z changes only the CE term; dual-pa ignores z entirely."""
    torch.manual_seed(0)
    td = SeekFollowVLA(make_config("tiny", "dual-td")).eval()
    with torch.no_grad():
        _, a = td(_batch(td, stage=(0, 0)))
        _, b = td(_batch(td, stage=(1, 1)))
    assert a["l_wp"] == pytest.approx(b["l_wp"]) and a["ce"] != pytest.approx(b["ce"])
    with pytest.raises(KeyError, match="stage"):
        batch = _batch(td)
        del batch["stage"]
        td(batch)
    torch.manual_seed(0)
    pa = SeekFollowVLA(make_config("tiny", "dual-pa")).eval()
    with torch.no_grad():
        la, _ = pa(_batch(pa, stage=(0, 0)))
        lb, _ = pa(_batch(pa, stage=(1, 1)))
    assert la.item() == lb.item()


def test_loss_without_valid_waypoints_is_ce_only():
    torch.manual_seed(0)
    td = SeekFollowVLA(make_config("tiny", "dual-td")).eval()
    batch = _batch(td)
    batch["waypoint_mask"] = torch.zeros(2, 10)
    with torch.no_grad():
        loss, logs = td(batch)
    assert logs["l_wp"] == 0.0 and loss.item() == pytest.approx(logs["ce"], rel=1e-6)


def test_model_can_fit_a_batch():
    """Gradients reach router and heads the right way: a few Adam steps on one batch cut the loss."""
    torch.manual_seed(0)
    model = SeekFollowVLA(make_config("tiny", "dual-td")).train()
    batch = _batch(model, seed=1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    first = None
    for _ in range(25):
        loss, _ = model(batch)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final, logs = model.eval()(batch)
    assert final.item() < 0.3 * first
    assert logs["ce"] < 0.2  # the router learnt the stage labels of this batch
