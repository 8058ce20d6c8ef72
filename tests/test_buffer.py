"""EpisodeReplayBuffer: episode boundaries, write pointer, time-feature relabelling, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rt.deep.buffer import EpisodeReplayBuffer

# Test observations carry their own provenance: obs = (episode id, absolute counter g,
# step t in the episode, remaining time (T - t) / T).  action = 2 g, reward = g / 2,
# next_obs = obs of the following step.  Every float here is exact in float32.
T = 30


def _obs(ep: int, g: int, t: int) -> list[float]:
    return [ep, g, t, (T - t) / T]


def fill(buf: EpisodeReplayBuffer, lengths, *, end_last: bool = True, terminate_every: int = 2):
    """Write episodes of the given lengths; episode k terminates if k % terminate_every == 0,
    else it is truncated.  With ``end_last=False`` the last episode stays unfinished.
    Returns the per-transition records (ep, g, t, terminated, episode_end)."""
    records = []
    g = buf.total
    for k, n in enumerate(lengths):
        ep = buf.current_episode
        for t in range(n):
            last = t == n - 1 and (end_last or k < len(lengths) - 1)
            term = last and k % terminate_every == 0
            buf.add(_obs(ep, g, t), [2 * g], g / 2, _obs(ep, g + 1, t + 1), term, last)
            records.append((ep, g, t, term, last))
            g += 1
    return records


def _expected_length(g0: int, max_len: int, ep_of: dict, total: int) -> int:
    """Reference: count forward from g0 while in the same episode and before the newest."""
    n = 0
    while n < max_len and g0 + n < total and ep_of[g0 + n] == ep_of[g0]:
        n += 1
    return n


def test_segments_stay_in_one_episode_and_before_write_pointer():
    rng = np.random.default_rng(0)
    buf = EpisodeReplayBuffer(4, 1, capacity=97)
    lengths = rng.integers(1, 31, size=40).tolist()  # ~620 transitions, wraps ~6 times
    records = fill(buf, lengths, end_last=False)
    ep_of = {g: ep for ep, g, *_ in records}
    total = buf.total
    assert total == sum(lengths) and len(buf) == 97
    oldest = total - 97
    # the oldest surviving transition is in the middle of its episode (its start overwritten)
    assert ep_of[oldest] == ep_of[oldest - 1]

    max_len = 12
    seg = buf.sample_segments(4000, max_len, rng)
    obs, mask, length = seg.obs.numpy(), seg.mask.numpy(), seg.length.numpy()
    assert seg.obs.dtype == torch.float32 and seg.reward.dtype == torch.float32
    assert seg.length.dtype == torch.int64 and seg.mask.dtype == torch.bool
    assert obs.shape == (4000, max_len, 4) and mask.shape == (4000, max_len)
    np.testing.assert_array_equal(mask, np.arange(max_len)[None] < length[:, None])
    assert length.min() >= 1 and length.max() <= max_len

    g = obs[..., 1]
    starts = g[:, 0].astype(int)
    # every state survives in the buffer and was written in order, one episode per segment
    assert (g[mask] >= oldest).all() and (g[mask] <= total - 1).all()
    steps = np.diff(g, axis=1)
    assert (steps[mask[:, 1:]] == 1).all()
    ep = obs[..., 0]
    assert (ep[mask] == np.broadcast_to(ep[:, :1], ep.shape)[mask]).all()
    # the within-episode step also advances by one (no boundary crossing)
    assert (np.diff(obs[..., 2], axis=1)[mask[:, 1:]] == 1).all()
    # rewards belong to the states; padding is zero
    np.testing.assert_array_equal(seg.reward.numpy()[mask], g[mask] / 2)
    assert (seg.reward.numpy()[~mask] == 0).all() and (obs[~mask] == 0).all()
    # the length rule of the module docstring, exactly
    expected = np.array([_expected_length(s, max_len, ep_of, total) for s in starts])
    np.testing.assert_array_equal(length, expected)
    # starts are uniform over the stored transitions
    counts = np.bincount(starts - oldest, minlength=97)
    assert counts.min() > 0 and counts.max() < 3 * 4000 / 97
    # the unfinished current episode is sampled up to its last stored transition
    assert (g[mask] == total - 1).any()


def test_one_long_episode_never_wraps_across_write_pointer():
    # the authors' buffer joins the newest transition to the oldest surviving one here
    rng = np.random.default_rng(1)
    buf = EpisodeReplayBuffer(4, 1, capacity=10)
    fill(buf, [57], end_last=False)  # one episode, 57 > capacity, same episode id everywhere
    seg = buf.sample_segments(500, 8, rng)
    g, mask, length = seg.obs[..., 1].numpy(), seg.mask.numpy(), seg.length.numpy()
    assert (g[mask] >= 47).all() and (g[mask] <= 56).all()
    assert (np.diff(g, axis=1)[mask[:, 1:]] == 1).all()
    np.testing.assert_array_equal(length, np.minimum(8, 57 - g[:, 0]))


def test_time_feature_relabelled_as_if_the_limit_fell_after_the_last_state():
    rng = np.random.default_rng(2)
    buf = EpisodeReplayBuffer(4, 1, capacity=1000, time_feature=True, time_limit=T)
    fill(buf, rng.integers(1, T + 1, size=15).tolist())
    seg = buf.sample_segments(300, 10, rng)
    obs, mask, length = seg.obs.numpy(), seg.mask.numpy(), seg.length.numpy()
    j = np.arange(obs.shape[1])
    expected = np.where(mask, (length[:, None] - j[None]) / T, 0.0)
    np.testing.assert_allclose(obs[..., 3], expected, rtol=0, atol=1e-7)
    # the last real state has one step left (1/T), the state after it would have 0
    np.testing.assert_allclose(obs[np.arange(300), length - 1, 3], 1 / T, rtol=1e-6)
    # other components untouched: the stored state of counter g has step t = obs[..., 2]
    idx = obs[..., 1][mask].astype(int)
    assert (buf.obs[idx, 1] == idx).all()  # no wrap here: slot == counter
    np.testing.assert_array_equal(obs[..., :3][mask], buf.obs[idx, :3])
    # sample() returns the stored observations unchanged
    batch = buf.sample(256, rng)
    stored = batch.obs.numpy()
    np.testing.assert_allclose(stored[:, 3], (T - stored[:, 2]) / T, atol=1e-7)


def test_time_feature_requires_time_limit():
    with pytest.raises(ValueError, match="time_limit"):
        EpisodeReplayBuffer(4, 1, 10, time_feature=True)


def test_sample_batch_fields_and_not_done():
    rng = np.random.default_rng(3)
    buf = EpisodeReplayBuffer(4, 1, capacity=50)
    records = fill(buf, [7, 5, 9, 4, 6, 8, 3, 10])  # wraps; episodes alternate term / trunc
    by_g = {g: (term, end) for _, g, _, term, end in records}
    b = buf.sample(2000, rng)
    for name in ("obs", "action", "reward", "next_obs", "not_done"):
        assert getattr(b, name).dtype == torch.float32
    assert b.obs.shape == (2000, 4) and b.action.shape == (2000, 1)
    assert b.reward.shape == (2000,) and b.next_obs.shape == (2000, 4)
    assert b.not_done.shape == (2000,)
    g = b.obs[:, 1].numpy().astype(int)
    assert (g >= buf.total - 50).all()
    np.testing.assert_array_equal(b.action[:, 0].numpy(), 2 * g)
    np.testing.assert_array_equal(b.reward.numpy(), g / 2)
    np.testing.assert_array_equal(b.next_obs[:, 1].numpy(), g + 1)
    expected_nd = np.array([0.0 if by_g[x][0] else 1.0 for x in g])
    np.testing.assert_array_equal(b.not_done.numpy(), expected_nd)
    # all three kinds were sampled: terminal, truncated episode end, ordinary step
    kinds = {by_g[x] for x in g}
    assert kinds == {(True, True), (False, True), (False, False)}


def test_state_dict_round_trip_gives_identical_samples(tmp_path):
    rng = np.random.default_rng(4)
    a = EpisodeReplayBuffer(4, 1, capacity=64, time_feature=True, time_limit=T)
    fill(a, rng.integers(1, 25, size=12).tolist(), end_last=False)
    path = tmp_path / "buf.npz"
    np.savez(path, **a.state_dict())
    b = EpisodeReplayBuffer(4, 1, capacity=64, time_feature=True, time_limit=T)
    with np.load(path) as f:
        b.load_state_dict(dict(f))

    def draws(buf, seed):
        r = np.random.default_rng(seed)
        return buf.sample(32, r), buf.sample_segments(40, 9, r)

    for buf_a, buf_b in ((a, b), (a, b)):
        (ba, sa), (bb, sb) = draws(buf_a, 7), draws(buf_b, 7)
        for name in ("obs", "action", "reward", "next_obs", "not_done"):
            assert torch.equal(getattr(ba, name), getattr(bb, name))
        for name in ("obs", "reward", "length", "mask"):
            assert torch.equal(getattr(sa, name), getattr(sb, name))
        # continuing the unfinished episode in both keeps them identical
        fill(a, [5, 3], end_last=False)
        fill(b, [5, 3], end_last=False)
    np.testing.assert_array_equal(a.episode, b.episode)
    assert (a.ptr, a.size, a.total, a.current_episode) == (
        b.ptr,
        b.size,
        b.total,
        b.current_episode,
    )


def test_state_dict_of_partly_filled_buffer_and_mismatch():
    a = EpisodeReplayBuffer(4, 1, capacity=64)
    fill(a, [3, 4])
    sd = a.state_dict()
    assert sd["obs"].shape == (7, 4)
    b = EpisodeReplayBuffer(4, 1, capacity=64)
    b.load_state_dict(sd)
    np.testing.assert_array_equal(a.obs, b.obs)
    with pytest.raises(ValueError, match="capacity"):
        EpisodeReplayBuffer(4, 1, capacity=32).load_state_dict(sd)
    with pytest.raises(ValueError, match="time_feature"):
        EpisodeReplayBuffer(4, 1, capacity=64, time_feature=True, time_limit=T).load_state_dict(sd)


def test_bad_input_raises():
    buf = EpisodeReplayBuffer(4, 1, capacity=8)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4, rng)
    with pytest.raises(ValueError, match="empty"):
        buf.sample_segments(4, 5, rng)
    with pytest.raises(ValueError, match="episode_end"):
        buf.add(_obs(0, 0, 0), [0], 0.0, _obs(0, 1, 1), terminated=True, episode_end=False)
    with pytest.raises(ValueError, match="obs_dim=4"):
        buf.add([0, 0, 0], [0], 0.0, _obs(0, 1, 1), False, False)
    with pytest.raises(ValueError, match="act_dim=1"):
        buf.add(_obs(0, 0, 0), [0, 0], 0.0, _obs(0, 1, 1), False, False)
    with pytest.raises(ValueError, match="reward"):
        buf.add(_obs(0, 0, 0), [0], float("nan"), _obs(0, 1, 1), False, False)
    buf.add(_obs(0, 0, 0), [0], 0.0, _obs(0, 1, 1), False, False)
    with pytest.raises(ValueError, match="max_len"):
        buf.sample_segments(4, 0, rng)
    with pytest.raises(ValueError, match="capacity"):
        EpisodeReplayBuffer(4, 1, capacity=0)


def test_heldout_split_separates_episodes_and_covers_each_side_uniformly():
    buf = EpisodeReplayBuffer(4, 1, capacity=500, time_feature=True, time_limit=T)
    fill(buf, [7, 3, 12, 5, 9, 4, 11, 6] * 6, end_last=False)  # wraps the ring
    rng = np.random.default_rng(0)
    k = 3
    ep_of_train = buf.sample_segments(4000, 5, rng, split="train", holdout_every=k).obs[..., 0]
    held = buf.sample_segments(4000, 5, rng, split="heldout", holdout_every=k)
    ep_of_held = held.obs[..., 0]
    train_mask = buf.sample_segments(4000, 5, rng, split="train", holdout_every=k).mask
    assert train_mask.any()
    starts_train = ep_of_train[:, 0].long()
    starts_held = ep_of_held[:, 0].long()
    assert torch.all(starts_train % k != 0) and torch.all(starts_held % k == 0)
    # segments still stay inside their episode
    assert torch.all((ep_of_held == ep_of_held[:, :1]) | ~held.mask)
    # uniform over the split's stored transitions: compare with the stored counts
    stored = buf.episode if buf.size == buf.capacity else buf.episode[: buf.size]
    for ep in np.unique(stored[stored % k == 0])[:5]:
        expected = (stored == ep).sum() / (stored % k == 0).sum()
        observed = float((starts_held == ep).float().mean())
        assert abs(observed - expected) < 4 * np.sqrt(expected * (1 - expected) / 4000) + 1e-3
    with pytest.raises(ValueError, match="holdout_every"):
        buf.sample_segments(4, 5, rng, split="heldout")
    with pytest.raises(ValueError, match="split"):
        buf.sample_segments(4, 5, rng, split="test", holdout_every=k)
    empty = EpisodeReplayBuffer(4, 1, capacity=50)
    fill(empty, [4], end_last=False)  # only episode 0, which is held out for every k
    with pytest.raises(ValueError, match="no stored transition"):
        empty.sample_segments(4, 5, rng, split="train", holdout_every=k)
