"""Axial attention, STLM, ASLM, SPLB and the discriminator (Sec. III-B, Eqs. 9-21)."""

import math

import pytest
import torch

from dasp.config import DiscriminatorConfig
from dasp.nets.attention import AxialAttention
from dasp.nets.discriminator import (
    Discriminator,
    PatchDiscriminator,
    build_discriminator,
    normalize_depth_sequence,
)
from dasp.nets.splb import ASLM, SPLB, STLM


def _depth(b, t, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, t, 1, h, w, generator=g) * 50 + 1


def _disc(**kw):
    torch.manual_seed(0)
    return Discriminator(DiscriminatorConfig(**kw)).eval()


def _n_params(m):
    return sum(p.numel() for p in m.parameters())


# ---------------------------------------------------------------- axial attention


@pytest.mark.parametrize("axis", ["h", "w"])
@pytest.mark.parametrize("size", [(5, 7), (1, 4), (6, 1)])
def test_axial_attention_any_size(axis, size):
    attn = AxialAttention(8, 4, axis)
    x = torch.randn(2, 8, *size)
    assert attn(x).shape == x.shape


def test_axial_attention_heads_fallback_to_gcd():
    assert AxialAttention(6, 4, "w").heads == 2
    assert AxialAttention(7, 4, "h").heads == 1
    assert AxialAttention(16, 4, "h").heads == 4
    assert AxialAttention(6, 4, "w")(torch.randn(1, 6, 3, 5)).shape == (1, 6, 3, 5)
    with pytest.raises(ValueError):
        AxialAttention(8, 4, "t")


@pytest.mark.parametrize("axis", ["h", "w"])
def test_axial_attention_mixes_only_along_its_axis(axis):
    torch.manual_seed(0)
    attn = AxialAttention(8, 2, axis)
    x = torch.randn(1, 8, 5, 7)
    x2 = x.clone()
    # Random across channels: a constant shift would be erased by the pre-LayerNorm.
    x2[:, :, 2, 3] += torch.randn(8)
    changed = (attn(x2) - attn(x)).abs().amax(dim=1)[0] > 1e-6  # H x W
    expected = torch.zeros(5, 7, dtype=torch.bool)
    if axis == "w":
        expected[2, :] = True  # the whole row, and nothing else
    else:
        expected[:, 3] = True  # the whole column, and nothing else
    assert torch.equal(changed, expected)


@pytest.mark.parametrize("axis", ["h", "w"])
def test_axial_attention_is_permutation_equivariant_along_its_axis(axis):
    torch.manual_seed(0)
    attn = AxialAttention(8, 4, axis)
    x = torch.randn(2, 8, 6, 9)
    dim = 2 if axis == "h" else 3
    perm = torch.randperm(x.shape[dim], generator=torch.Generator().manual_seed(1))
    out_of_permuted = attn(x.index_select(dim, perm))
    assert torch.allclose(out_of_permuted, attn(x).index_select(dim, perm), atol=1e-5)


def test_axial_attention_matches_hand_computed_single_head():
    torch.manual_seed(0)
    attn = AxialAttention(4, 1, "w")
    x = torch.randn(1, 4, 2, 3)
    row = x[0, :, 1, :].T  # W x C: the row h = 1
    q, k, v = attn.qkv(attn.norm(row)).split(4, dim=-1)
    weights = torch.softmax(q @ k.T / math.sqrt(4), dim=-1)
    expected = attn.proj(weights @ v).T  # C x W
    assert torch.allclose(attn(x)[0, :, 1, :], expected, atol=1e-5)


# ---------------------------------------------------------------- STLM / ASLM / SPLB


def _stlm_frames(stlm, seq):
    """Run STLM on B x T x C x H x W and return the same layout."""
    b, t = seq.shape[:2]
    return stlm(seq.flatten(0, 1), t).view(seq.shape)


def _frames_changed_by(stlm, seq):
    """``changed(frame)``: which output frames change when input frame ``frame`` is perturbed."""
    base = _stlm_frames(stlm, seq)

    def changed(frame):
        s = seq.clone()
        s[:, frame] += torch.randn_like(s[:, frame])
        diff = (_stlm_frames(stlm, s) - base).abs().flatten(2).amax(dim=2)[0]
        return [bool(d > 1e-6) for d in diff]

    return changed


def test_stlm_output_of_frame_t_depends_on_frames_t_and_t_plus_1_only():
    torch.manual_seed(0)
    stlm = STLM(8, reduction=2, heads=2)
    seq = torch.randn(1, 4, 8, 6, 10)
    changed_frames = _frames_changed_by(stlm, seq)
    assert changed_frames(0) == [True, False, False, False]
    assert changed_frames(2) == [False, True, True, False]
    # The last frame is its own successor (replicated time padding).
    assert changed_frames(3) == [False, False, True, True]


def test_axial_stlm_mixes_neighbouring_frames_through_its_time_convolution():
    """The (W, T) / (H, T) reading: frame t sees x_t (difference) and x_t..x_{t+2} (the conv of x_{t+1})."""
    torch.manual_seed(0)
    stlm = STLM(8, reduction=2, heads=2, temporal="axial")
    seq = torch.randn(1, 5, 8, 6, 10)
    changed_frames = _frames_changed_by(stlm, seq)
    assert changed_frames(0) == [True, False, False, False, False]  # only through its conv's past tap
    assert changed_frames(2) == [True, True, True, False, False]
    # The last frame's conv is replicated: frame 4 sees frames 3 and 4.
    assert changed_frames(4) == [False, False, True, True, True]


def test_axial_stlm_rows_and_columns_are_independent_of_other_rows_and_columns():
    """Each (W, T) convolution runs within one row and each (H, T) one within one column."""
    torch.manual_seed(0)
    stlm = STLM(4, reduction=2, heads=1, temporal="axial")
    seq = torch.randn(2, 3, 2, 5, 6)  # B x T x C/r x H x W
    planes = STLM._time_conv(seq, stlm.diff_w, 3)
    s = seq.clone()
    s[:, :, :, 0] += 1.0  # row 0 of every frame
    changed = (STLM._time_conv(s, stlm.diff_w, 3) - planes).abs().amax(dim=(0, 1, 2, 4))
    assert changed[0] > 0 and torch.all(changed[1:] == 0)
    planes_h = STLM._time_conv(seq, stlm.diff_h, 4)
    s = seq.clone()
    s[..., 0] += 1.0  # column 0
    changed = (STLM._time_conv(s, stlm.diff_h, 4) - planes_h).abs().amax(dim=(0, 1, 2, 3))
    assert changed[0] > 0 and torch.all(changed[1:] == 0)


def test_stlm_single_frame_equals_a_frame_of_a_static_sequence():
    """T = 1: the difference is conv3x3(x) - x, as for every frame of a constant sequence."""
    torch.manual_seed(0)
    stlm = STLM(8, reduction=2, heads=2)
    frame = torch.randn(2, 8, 5, 7)
    single = stlm(frame, 1)
    static = _stlm_frames(stlm, frame[:, None].expand(2, 3, 8, 5, 7).contiguous())
    for t in range(3):
        assert torch.allclose(static[:, t], single, atol=1e-6)
    # Not degenerate: the gates depend on the content, so F_t is not a fixed multiple of X_t.
    assert not torch.allclose(single / frame, (single / frame).mean(), atol=1e-2)


def test_stlm_rejects_a_batch_that_is_not_whole_sequences():
    with pytest.raises(ValueError):
        STLM(8)(torch.randn(5, 8, 4, 4), 2)


@pytest.mark.parametrize("size", [(5, 7), (1, 3), (3, 1)])
def test_modules_keep_shape_on_odd_and_degenerate_sizes(size):
    x = torch.randn(6, 8, *size)
    assert STLM(8, 2, 4)(x, 3).shape == x.shape
    assert ASLM(8, 4)(x).shape == x.shape
    for stlm, aslm in [(True, True), (True, False), (False, True)]:
        assert SPLB(8, stlm, aslm, 2, 4)(x, 3).shape == x.shape


def test_aslm_is_frame_by_frame():
    torch.manual_seed(0)
    aslm = ASLM(8, 2)
    x = torch.randn(4, 8, 6, 6)
    x2 = x.clone()
    x2[1] += 1.0
    diff = (aslm(x2) - aslm(x)).flatten(1).abs().amax(dim=1)
    assert diff[1] > 1e-4 and torch.all(diff[[0, 2, 3]] == 0)


def test_splb_split_routes_halves_to_stlm_and_aslm():
    """Eq. 21: X_t (first half) goes to STLM, X_s (second half) to ASLM."""
    torch.manual_seed(0)
    block = SPLB(16, True, True, 2, 2)
    seen = {}
    block.stlm.register_forward_hook(lambda m, i, o: seen.update(stlm=i[0]))
    block.aslm.register_forward_hook(lambda m, i, o: seen.update(aslm=i[0]))
    x = torch.randn(6, 16, 4, 6)
    assert block(x, 3).shape == x.shape
    assert torch.equal(seen["stlm"], x[:, :8]) and torch.equal(seen["aslm"], x[:, 8:])
    with pytest.raises(ValueError):
        SPLB(16, False, False)
    with pytest.raises(ValueError):
        SPLB(15, True, True)


# ---------------------------------------------------------------- discriminator


@pytest.mark.parametrize("t", [1, 2, 3, 5])
@pytest.mark.parametrize("hw", [(64, 96), (96, 160)])
def test_discriminator_patch_shapes(t, hw):
    d = _disc(num_frames=t)
    with torch.no_grad():
        out = d(_depth(2, t, *hw))
    assert out.shape == (2, 1, hw[0] // 32, hw[1] // 32)
    assert torch.isfinite(out).all()


def test_discriminator_rejects_bad_inputs():
    d = _disc(num_frames=3)
    with pytest.raises(ValueError, match="num_frames"):
        d(_depth(1, 2, 64, 96))
    with pytest.raises(ValueError, match="32"):
        d(_depth(1, 3, 64, 80))
    with pytest.raises(ValueError):
        d(torch.rand(1, 3, 64, 96))


def test_normalize_depth_sequence_per_map():
    seq = _depth(2, 3, 8, 12)
    n = normalize_depth_sequence(seq)
    assert torch.allclose(n.mean(dim=(-2, -1)), torch.ones(2, 3, 1))
    assert torch.allclose(normalize_depth_sequence(n), n)
    scales = torch.tensor([0.5, 3.0, 40.0]).view(1, 3, 1, 1, 1)
    assert torch.allclose(normalize_depth_sequence(seq * scales), n, atol=1e-6)
    assert torch.isfinite(normalize_depth_sequence(torch.zeros(1, 1, 1, 4, 4))).all()


def test_discriminator_is_scale_invariant_per_frame():
    d = _disc()
    x = _depth(2, 3, 64, 96)
    with torch.no_grad():
        ref = d(x)
        assert torch.allclose(d(2 * x), ref, atol=1e-5)
        scales = torch.tensor([0.1, 7.0, 300.0]).view(1, 3, 1, 1, 1)
        assert torch.allclose(d(x * scales), ref, atol=1e-4)
        # ... but not invariant to structure.
        assert not torch.allclose(d(x.flip(-1)), ref, atol=1e-4)


def _count_calls(model, cls):
    calls = []
    for m in model.modules():
        if isinstance(m, cls):
            m.register_forward_hook(lambda *_: calls.append(1))
    return calls


@pytest.mark.parametrize(
    "kw, stlm_runs, aslm_runs",
    [({}, True, True), ({"use_aslm": False}, True, False), ({"use_stlm": False}, False, True)],
)
def test_switches_change_what_runs(kw, stlm_runs, aslm_runs):
    d = _disc(num_blocks=4, **kw)
    stlm_calls, aslm_calls = _count_calls(d, STLM), _count_calls(d, ASLM)
    with torch.no_grad():
        d(_depth(1, 3, 64, 96))
    assert len(stlm_calls) == (4 if stlm_runs else 0)
    assert len(aslm_calls) == (4 if aslm_runs else 0)
    for block in d.blocks:
        assert (block.stlm is not None) == stlm_runs
        assert (block.aslm is not None) == aslm_runs


def test_switches_change_parameter_counts():
    counts = {
        name: _n_params(_disc(**kw))
        for name, kw in [("full", {}), ("stlm", {"use_aslm": False}), ("aslm", {"use_stlm": False})]
    }
    assert len(set(counts.values())) == 3, counts
    with pytest.raises(ValueError):
        DiscriminatorConfig(use_stlm=False, use_aslm=False)


def test_only_stlm_makes_the_discriminator_see_frame_order():
    """ASLM alone is per frame and the head averages over time, so it ignores order; STLM does not."""
    x = _depth(2, 3, 64, 96)
    for kw, order_matters in [
        ({}, True),
        ({"use_aslm": False}, True),
        ({"use_stlm": False}, False),
    ]:
        d = _disc(**kw)
        with torch.no_grad():
            same = torch.allclose(d(x.flip(1)), d(x), atol=1e-5)
        assert same != order_matters, kw


@pytest.mark.parametrize("t", [1, 3])
def test_gradients_reach_every_input_frame(t):
    """L_G (Eq. 23) trains the depth net through D: every frame's depth must get a gradient."""
    d = _disc(num_frames=t)
    x = _depth(2, t, 64, 96).requires_grad_(True)
    ((d(x) - 1) ** 2).mean().backward()
    assert torch.isfinite(x.grad).all()
    assert (x.grad.flatten(2).abs().amax(dim=2) > 0).all()
    assert all(p.grad is not None for p in d.parameters())


# ---------------------------------------------------------------- plain PatchGAN (Table III #1, #2)


@pytest.mark.parametrize("t", [1, 3, 5])
def test_patch_discriminator_shapes_and_scale_invariance(t):
    torch.manual_seed(0)
    disc = build_discriminator(DiscriminatorConfig(kind="patch", num_frames=t, base_channels=8))
    assert isinstance(disc, PatchDiscriminator)
    depth = _depth(2, t, 64, 96)
    out = disc(depth)
    assert out.shape == (2, 1, 8, 12)
    # Each map is normalised by its own mean: per-frame rescaling does not change the logits.
    scales = torch.tensor([3.0, 0.5, 7.0, 2.0, 0.1])[:t].view(1, t, 1, 1, 1)
    assert torch.allclose(disc(depth * scales), out, atol=1e-5)
    # And it sees frame order when T > 1 (the frames are its input channels).
    if t > 1:
        assert not torch.allclose(disc(depth.flip(1)), out, atol=1e-4)


def test_patch_discriminator_is_much_smaller_than_splb_and_rejects_bad_inputs():
    patch = build_discriminator(DiscriminatorConfig(kind="patch"))
    splb = build_discriminator(DiscriminatorConfig())
    assert isinstance(splb, Discriminator) and _n_params(patch) < _n_params(splb) / 5
    with pytest.raises(ValueError, match="num_frames"):
        patch(_depth(1, 2, 64, 64))
    with pytest.raises(ValueError, match="divisible by 32"):
        patch(_depth(1, 3, 60, 64))
