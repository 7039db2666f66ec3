"""The policy network encodes each distinct real frame once and never padding."""

from __future__ import annotations

import pytest
import torch

from trainer.core.config import make_config
from trainer.data.dataset import Stats
from trainer.policy.model import Policy, feature_side


def _stats(K: int) -> Stats:
    return Stats(
        action_mean=(0.0,) * 3,
        action_std=(1.0,) * 3,
        proprio_mean=(0.0,) * 2,
        proprio_std=(1.0,) * 2,
        task_dim=0,
        oracle_dim=0,
        max_keyframes=K,
        history_len=0,
        history_horizon_s=4.0,
        history_stride_s=1.0,
        control_rate_hz=50.0,
        obs_rate_hz=15.0,
    )


def test_only_distinct_real_frames_reach_the_encoder():
    cfg = make_config(
        "small",
        method="bpp",
        image_size=32,
        chunk=4,
        encoder_width=8,
        d_model=32,
        n_layers=1,
        n_heads=2,
    )
    m = Policy(cfg, _stats(3), n_cams=1)
    seen = []
    m.encoders[0].register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[0]))
    B = 4
    batch = {
        # 2 distinct current frames + 1 keyframe shared by two samples.
        "frames": [torch.zeros(3, 32, 32, 3, dtype=torch.uint8)],
        "cur": torch.tensor([[0], [1], [0], [1]]),
        "kf": torch.tensor([[[2], [0], [0]], [[2], [0], [0]], [[0], [0], [0]], [[0], [0], [0]]]),
        "kf_valid": torch.tensor([[1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.bool),
        "proprio": torch.zeros(B, 2),
        "task": torch.zeros(B, 0),
        "oracle": torch.zeros(B, 0),
    }
    out = m(batch, torch.randn(B, 4, 3), torch.randint(0, 100, (B,)))
    assert seen == [3] and out.shape == (B, 4, 3)
    memory, pad, cond = m.observation(batch)
    assert cond is not None and cond.shape == (B, 32)
    hw = feature_side(32) ** 2
    assert memory.shape == (B, 1 + hw + 3 * hw, 32)
    # Padding slots are hidden from attention: sample 2 sees no keyframe tokens.
    assert pad[2, 1 + hw :].all() and not pad[0, 1 + hw : 1 + 2 * hw].any()


def _tiny(method: str, **kw):
    return make_config(
        "small",
        method=method,
        image_size=32,
        chunk=4,
        encoder_width=8,
        d_model=32,
        n_layers=1,
        n_heads=2,
        **kw,
    )


def _batch(B: int, task: torch.Tensor, kf_valid: torch.Tensor) -> dict:
    return {
        "frames": [torch.zeros(2, 32, 32, 3, dtype=torch.uint8)],
        "cur": torch.zeros(B, 1, dtype=torch.long),
        "kf": torch.ones(B, 3, 1, dtype=torch.long),
        "kf_valid": kf_valid,
        "proprio": torch.zeros(B, 2),
        "task": task,
        "oracle": torch.zeros(B, 0),
    }


def test_global_conditioning_reaches_every_query():
    """With global_cond the task vector and the occupied keyframe slots enter each query's
    residual stream directly; without it only through one attended memory token."""
    stats = Stats(**{**_stats(3).__dict__, "task_dim": 4})
    torch.manual_seed(0)
    m = Policy(_tiny("bpp"), stats, n_cams=1).eval()
    noisy, k = torch.zeros(2, 4, 3), torch.tensor([50, 50])
    none = torch.zeros(2, 3, dtype=torch.bool)
    two = torch.tensor([[True, True, False]] * 2)
    base = _batch(2, torch.tensor([[1.0, 0, 0, 0]] * 2), none)
    other_task = _batch(2, torch.tensor([[0, 0, 0, 1.0]] * 2), none)
    # Same frames, same (padding) keyframe images: only the occupied-slot count differs.
    more_kf = _batch(2, torch.tensor([[1.0, 0, 0, 0]] * 2), two)
    with torch.no_grad():
        a = m(base, noisy, k)
        assert not torch.allclose(a, m(other_task, noisy, k))
        assert not torch.allclose(a, m(more_kf, noisy, k))
    legacy = Policy(_tiny("bpp", global_cond=False), stats, n_cams=1)
    assert legacy.cond_mlp is None and legacy.observation(base)[2] is None
    # The ablation without the count vector: only the padding mask tells the count.
    torch.manual_seed(0)
    blind = Policy(_tiny("bpp", keyframe_count_cond=False), stats, n_cams=1).eval()
    assert blind.cond_mlp is not None and blind.cond_mlp[0].in_features == 2 + 4
    with torch.no_grad():
        assert torch.equal(blind.observation(base)[2], blind.observation(more_kf)[2])


def test_ptp_predicts_past_actions_as_extra_queries():
    stats = Stats(**{**_stats(0).__dict__, "history_len": 3})
    m = Policy(_tiny("ptp"), stats, n_cams=1)
    assert m.n_past == 3
    B = 2
    batch = {
        "frames": [torch.zeros(2, 32, 32, 3, dtype=torch.uint8)],
        "cur": torch.zeros(B, 1, dtype=torch.long),
        "hist": torch.ones(B, 3, 1, dtype=torch.long),
        "hist_valid": torch.ones(B, 3, dtype=torch.bool),
        "proprio": torch.zeros(B, 2),
        "task": torch.zeros(B, 0),
        "oracle": torch.zeros(B, 0),
    }
    out = m(batch, torch.randn(B, 3 + 4, 3), torch.randint(0, 100, (B,)))
    assert out.shape == (B, 7, 3)
    assert Policy(_tiny("naive"), stats, n_cams=1).n_past == 0


@pytest.mark.parametrize(("stride", "side"), [(32, 1), (16, 2), (8, 4), (4, 8)])
def test_a_smaller_encoder_stride_gives_a_32px_frame_more_image_tokens(stride, side):
    """The encoder's output stride sets the image tokens of a frame: one per 32x32 px at the
    standard stride, a 4x4 grid of a 32 px frame at stride 8, the channels unchanged."""
    from trainer.policy.model import ResNet

    assert feature_side(32, stride) == side and feature_side(64, stride) == 2 * side
    net = ResNet("resnet10", 8, stride)
    assert net(torch.zeros(2, 3, 32, 32)).shape == (2, 64, side, side)
    policy = Policy(_tiny("bpp", feature_stride=stride), _stats(2), n_cams=2)
    assert policy.n_spatial == side * side
    assert (
        policy.encode_frames([torch.zeros(3, 32, 32, 3, dtype=torch.uint8)] * 2)[0].shape[1]
        == side**2
    )


@pytest.mark.parametrize(("stride", "size"), [(8, 32), (4, 32), (8, 30)])
def test_patch_tokens_are_each_a_linear_map_of_their_own_patch(stride, size):
    """`--image-encoder patch` gives as many tokens as the ResNet at the same stride (a
    frame whose side is not a multiple of the patch is padded, not cropped), and each token
    reads only its own patch, linearly: a pixel changed in one patch moves that patch's
    token alone, by an amount proportional to the change."""
    from trainer.policy.model import PatchEmbed, ResNet

    side = feature_side(size, stride)
    resnet = ResNet("resnet10", 8, stride)(torch.zeros(1, 3, size, size))
    net = PatchEmbed(stride, 64)
    x = torch.rand(1, 3, size, size) * 2 - 1
    base = net(x)
    assert base.shape == resnet.shape == (1, 64, side, side)
    cell = (side - 1, 1)  # the last row of patches is the padded one when size % stride
    y, x0 = cell[0] * stride, cell[1] * stride + stride // 2
    moved = []
    for step in (0.5, 1.0):
        x2 = x.clone()
        x2[0, :, y, x0] += step
        moved.append(net(x2) - base)
    changed = (moved[0].abs().sum(1)[0] > 1e-6).nonzero().tolist()
    assert changed == [list(cell)]
    assert torch.allclose(moved[1], 2 * moved[0], atol=1e-5)
    policy = Policy(_tiny("bpp", image_encoder="patch", feature_stride=stride), _stats(2), 1)
    assert isinstance(policy.encoders[0], PatchEmbed) and policy.n_spatial == side**2
    frames = [torch.zeros(3, size, size, 3, dtype=torch.uint8)]
    assert policy.encode_frames(frames)[0].shape == (3, side**2, 32)


def test_a_run_saved_before_the_patch_encoder_loads_with_the_resnet():
    """Configs saved before `image_encoder` existed were ResNet runs, and load as such."""
    from trainer.core.config import TrainConfig

    saved = _tiny("bpp").to_json()
    del saved["image_encoder"]
    assert TrainConfig.from_json(saved, "config.json").image_encoder == "resnet"


def test_keypoint_pooling_reads_where_a_feature_is():
    """A spatial softmax reports the place of the strongest response as a coordinate: a
    map lit in one cell gives that cell's x and y in [-1, 1] (sharp once the temperature
    is low), and moving the cell moves the keypoint by as much."""
    from trainer.policy.model import KeypointPool

    pool = KeypointPool(channels=1, k=1, side=8)
    with torch.no_grad():
        pool.conv.weight.fill_(1.0)
        pool.conv.bias.zero_()
        pool.log_temp.fill_(-3.0)
    fm = torch.zeros(2, 1, 8, 8)
    fm[0, 0, 1, 6] = 1.0  # row 1 (y), column 6 (x)
    fm[1, 0, 5, 2] = 1.0
    out = pool(fm)
    assert out.shape == (2, 2 * 1 + 1)
    cell = 2 / 7  # eight cells spanning [-1, 1]
    assert torch.allclose(out[0, :2], torch.tensor([-1 + 6 * cell, -1 + 1 * cell]), atol=0.02)
    assert torch.allclose(out[1, :2], torch.tensor([-1 + 2 * cell, -1 + 5 * cell]), atol=0.02)
    assert torch.allclose(out[:, 2], torch.full((2,), 1 / 64))  # the map's mean


def test_keypoint_pooling_gives_one_token_per_frame_at_any_stride():
    """`image_pool keypoints` turns each camera's frame into one token whatever the map's
    size, and the policy trains through it (gradients reach the keypoint conv)."""
    policy = Policy(
        _tiny("bpp", feature_stride=4, image_pool="keypoints", keypoints=8), _stats(3), n_cams=1
    )
    assert policy.n_spatial == 1
    frames = torch.randint(0, 255, (2, 32, 32, 3), dtype=torch.uint8)
    tok = policy.encode_frames([frames])[0]
    assert tok.shape == (2, 1, 32)
    batch = _batch(2, torch.zeros(2, 0), torch.ones(2, 3, dtype=torch.bool))
    batch["frames"] = [frames]
    out = policy(batch, torch.randn(2, 4, 3), torch.randint(0, 100, (2,)))
    out.square().mean().backward()
    assert policy.keypoints is not None and policy.keypoints.conv.weight.grad is not None
    assert policy.keypoints.conv.weight.grad.abs().sum() > 0


def test_a_patch_encoder_run_trains_saves_and_loads_as_one(dataset_dir, tmp_path):
    """`bpp-train --image-encoder patch` end to end: the run records the encoder, and the
    policy bpp-eval loads from it is built with patch embeddings and acts."""
    import json

    import numpy as np

    from tests.trainer.factory import TINY
    from trainer.cli import main as train_main
    from trainer.policy.loaded import load_policy
    from trainer.policy.model import PatchEmbed
    from trainer.policy.observation import Observation

    out = tmp_path / "patch"
    args = [str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--out", str(out)]
    extra = ["--image-encoder", "patch", "--feature-stride", "8"]
    assert train_main([*args, "--steps", "4", "--ckpt-every", "4", *TINY, *extra]) == 0
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["image_encoder"] == "patch" and cfg["feature_stride"] == 8
    policy = load_policy(out)
    assert all(isinstance(e, PatchEmbed) for e in policy.model.encoders)
    c = policy.config
    cams = {cam: np.zeros((48, 40, 3), np.uint8) for cam in c.cameras}  # resized as trained
    obs = Observation(
        images=cams,
        proprio=np.zeros(c.proprio_dim, np.float32),
        task_vector=np.zeros(c.task_dim, np.float32) if c.task_dim else None,
        keyframe_images=[cams],
        t_s=0.0,
    )
    chunk = policy.act(obs)
    assert chunk.shape == (cfg["chunk"], c.action_dim) and np.isfinite(chunk).all()
