"""Reward tweaker: discounted suffix sums, ranking loss (eq. (loss)) against a per-pair oracle,
ties, stability, pair drawing, and learning a linear r~ on a synthetic ranking task."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from rt.deep.buffer import EpisodeReplayBuffer, Segments
from rt.deep.pairs import draw_pairs
from rt.deep.tweaker import (
    RewardTweaker,
    discounted_suffix_sums,
    evaluate_on_segments,
    ranking_diagnostics,
    ranking_loss,
    suffix_sums,
    tweaker_update,
)
from tests.tweaker_reference import naive_ranking_loss


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Deep code runs with one torch thread (shared 2-core machine); restore afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def random_segments(seed: int, N: int = 7, L: int = 9, obs_dim: int = 3, integer_rewards=True):
    """Segments of variable lengths (1..L, L attained) in float64; integer rewards make ties."""
    g = torch.Generator().manual_seed(seed)
    length = torch.randint(1, L + 1, (N,), generator=g)
    length[0] = L
    mask = torch.arange(L)[None, :] < length[:, None]
    if integer_rewards:
        reward = torch.randint(-1, 2, (N, L), generator=g).double()
    else:
        reward = torch.randn(N, L, generator=g, dtype=torch.float64)
    reward = torch.where(mask, reward, 0.0)
    obs = torch.where(
        mask[..., None], torch.randn(N, L, obs_dim, generator=g, dtype=torch.float64), 0.0
    )
    return Segments(obs=obs, reward=reward, length=length, mask=mask)


def loop_suffix_sums(x: np.ndarray, length: np.ndarray, gamma: float) -> np.ndarray:
    G = np.zeros_like(x)
    for i in range(x.shape[0]):
        for k in range(length[i]):
            G[i, k] = sum(gamma ** (t - k) * x[i, t] for t in range(k, length[i]))
    return G


@pytest.mark.parametrize("gamma", [0.0, 0.3, 0.9, 0.99, 1.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_discounted_suffix_sums_match_a_direct_loop(gamma, seed):
    seg = random_segments(seed, integer_rewards=False)
    x = torch.randn(
        seg.mask.shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    G = discounted_suffix_sums(x, seg.mask, gamma)
    expected = loop_suffix_sums(x.numpy(), seg.length.numpy(), gamma)
    np.testing.assert_allclose(G.numpy(), expected, rtol=1e-12, atol=1e-12)
    assert (G[~seg.mask] == 0).all()  # padding values of x are ignored and G is 0 there


def test_suffix_sum_limits_gamma_one_and_zero():
    seg = random_segments(3, integer_rewards=False)
    x = torch.randn(seg.mask.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    xm = torch.where(seg.mask, x, 0.0)
    # gamma = 1: plain sums; gamma = 0: the first element only
    np.testing.assert_allclose(
        discounted_suffix_sums(x, seg.mask, 1.0).numpy(),
        suffix_sums(x, seg.mask).numpy(),
        rtol=1e-12,
    )
    plain = torch.flip(torch.cumsum(torch.flip(xm, (1,)), 1), (1,))
    np.testing.assert_allclose(suffix_sums(x, seg.mask).numpy(), plain.numpy(), rtol=1e-12)
    assert torch.equal(discounted_suffix_sums(x, seg.mask, 0.0), xm)
    with pytest.raises(ValueError, match="gamma"):
        discounted_suffix_sums(x, seg.mask, 1.5)


@pytest.mark.parametrize("gamma", [0.0, 0.8, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ranking_loss_matches_naive_value_and_gradient(gamma, seed):
    seg = random_segments(seed)
    pairs = draw_pairs(seg.mask, 200, torch.Generator().manual_seed(seed))
    r = torch.randn(seg.mask.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(9))
    r.requires_grad_(True)
    loss, stats = ranking_loss(r, seg.reward, seg.mask, gamma, 0, None, pairs=pairs)
    ref = naive_ranking_loss(r, seg.reward, seg.mask, gamma, pairs)
    assert 0 < stats.n_pairs < 200  # integer rewards: some pairs tie, some do not
    assert abs(loss.item() - ref.item()) <= 1e-12 * max(1.0, abs(ref.item()))
    (g,) = torch.autograd.grad(loss, r)
    (g_ref,) = torch.autograd.grad(ref, r)
    np.testing.assert_allclose(g.numpy(), g_ref.numpy(), rtol=1e-10, atol=1e-14)
    assert (g[~seg.mask] == 0).all() and g.abs().sum() > 0


def test_ranking_loss_matches_naive_gradient_wrt_network_parameters():
    torch.manual_seed(0)
    seg = random_segments(5, N=6, L=8, obs_dim=3)
    net = RewardTweaker(3, hidden=(8, 8)).double()
    pairs = draw_pairs(seg.mask, 150, torch.Generator().manual_seed(1))
    r = evaluate_on_segments(net, seg)
    loss, _ = ranking_loss(r, seg.reward, seg.mask, 0.9, 0, None, pairs=pairs)
    grads = torch.autograd.grad(loss, list(net.parameters()))
    r_ref = net(seg.obs)  # the naive path evaluates every (padded) state, unpacked
    ref = naive_ranking_loss(r_ref, seg.reward, seg.mask, 0.9, pairs)
    grads_ref = torch.autograd.grad(ref, list(net.parameters()))
    assert abs(loss.item() - ref.item()) < 1e-12
    for a, b in zip(grads, grads_ref, strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-9, atol=1e-13)


def test_generator_draw_equals_explicit_pairs_and_stats_match_definitions():
    seg = random_segments(4, integer_rewards=False)
    r = torch.randn(seg.mask.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    loss, stats = ranking_loss(r, seg.reward, seg.mask, 0.9, 300, torch.Generator().manual_seed(11))
    pairs = draw_pairs(seg.mask, 300, torch.Generator().manual_seed(11))
    loss2, stats2 = ranking_loss(r, seg.reward, seg.mask, 0.9, 0, None, pairs=pairs)
    assert loss.item() == loss2.item() and stats == stats2
    # stats by their definitions, from explicit loops / numpy
    R = loop_suffix_sums(seg.reward.numpy(), seg.length.numpy(), 1.0)
    U = loop_suffix_sums(r.numpy(), seg.length.numpy(), 0.9)
    i, n, j, m = pairs.numpy().T
    Ra, Rb, Ua, Ub = R[i, n], R[j, m], U[i, n], U[j, m]
    untied = Ra != Rb
    win = np.where(Ra > Rb, Ua, Ub)[untied]
    lose = np.where(Ra > Rb, Ub, Ua)[untied]
    assert stats.n_pairs == untied.sum()
    assert stats.tie_fraction == pytest.approx(1 - untied.mean())
    assert stats.accuracy == pytest.approx((win > lose).mean())
    assert stats.loss == pytest.approx(np.log1p(np.exp(-(win - lose))).mean(), rel=1e-10)
    corr = np.corrcoef(np.r_[Ua, Ub], np.r_[Ra, Rb])[0, 1]
    assert stats.return_correlation == pytest.approx(corr, rel=1e-9)


def test_constant_r_tilde_ranks_nothing_correctly():
    # U_win == U_lose counts as a wrong ranking; each pair costs log 2
    seg = random_segments(4, integer_rewards=False)
    r = torch.zeros(seg.mask.shape, dtype=torch.float64)
    loss, stats = ranking_loss(r, seg.reward, seg.mask, 0.9, 100, torch.Generator().manual_seed(0))
    assert stats.accuracy == 0.0 and loss.item() == pytest.approx(math.log(2), rel=1e-14)


def test_ties_are_skipped():
    seg = random_segments(6)
    r = torch.randn(seg.mask.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    pairs = draw_pairs(seg.mask, 400, torch.Generator().manual_seed(0))
    R = suffix_sums(seg.reward, seg.mask)
    tied = R[pairs[:, 0], pairs[:, 1]] == R[pairs[:, 2], pairs[:, 3]]
    assert 0 < tied.sum() < 400
    loss_all, stats_all = ranking_loss(r, seg.reward, seg.mask, 0.9, 0, None, pairs=pairs)
    loss_untied, stats_untied = ranking_loss(
        r, seg.reward, seg.mask, 0.9, 0, None, pairs=pairs[~tied]
    )
    assert loss_all.item() == pytest.approx(loss_untied.item(), rel=1e-13)
    assert stats_all.n_pairs == stats_untied.n_pairs == int((~tied).sum())
    assert stats_all.tie_fraction == pytest.approx(tied.double().mean().item())
    assert stats_untied.tie_fraction == 0.0


def test_only_ties_give_zero_loss_zero_gradient_and_no_step():
    seg = random_segments(7)
    seg.reward.zero_()  # every suffix returns 0: every pair ties
    torch.manual_seed(0)
    net = RewardTweaker(3, hidden=(8,)).double()
    r = evaluate_on_segments(net, seg)
    loss, stats = ranking_loss(r, seg.reward, seg.mask, 0.9, 64, torch.Generator().manual_seed(0))
    assert loss.item() == 0.0 and stats.n_pairs == 0 and stats.tie_fraction == 1.0
    assert math.isnan(stats.accuracy) and math.isnan(stats.return_correlation)
    loss.backward()
    assert all((p.grad == 0).all() for p in net.parameters())
    # after a real step Adam has momentum: a step on the all-tie batch would still move
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    first = tweaker_update(net, opt, random_segments(8), 0.9, 64, torch.Generator().manual_seed(0))
    assert first.n_pairs > 0
    before = [p.detach().clone() for p in net.parameters()]
    stats = tweaker_update(net, opt, seg, 0.9, 64, torch.Generator().manual_seed(0))
    assert stats.n_pairs == 0
    assert all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_huge_r_tilde_gives_finite_loss_and_gradients(dtype):
    seg = random_segments(8, integer_rewards=False)
    gen = torch.Generator().manual_seed(4)
    r = (1e3 * torch.randn(seg.mask.shape, generator=gen, dtype=torch.float64)).to(dtype)
    r.requires_grad_(True)
    pairs = draw_pairs(seg.mask, 300, torch.Generator().manual_seed(1))
    loss, stats = ranking_loss(r, seg.reward, seg.mask, 0.99, 0, None, pairs=pairs)
    (g,) = torch.autograd.grad(loss, r)
    assert torch.isfinite(loss) and torch.isfinite(g).all()
    # the naive exp-of-sums form overflows here; the stable form is ~ the hinge max(0, -margin)
    naive = naive_ranking_loss(r.detach().double(), seg.reward.double(), seg.mask, 0.99, pairs)
    assert not math.isfinite(naive.item())
    U = discounted_suffix_sums(r.detach().double(), seg.mask, 0.99)
    R = suffix_sums(seg.reward, seg.mask)
    i, n, j, m = pairs.unbind(1)
    sign = torch.sign(R[i, n] - R[j, m])
    margin = (sign * (U[i, n] - U[j, m]))[sign != 0]
    assert margin.abs().max() > 1e3  # sums of ~1e3 scale, e^margin overflows float64
    expected = F.softplus(-margin).mean().item()
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert stats.n_pairs == margin.numel()


def test_pairs_use_every_offset_uniformly():
    seg = random_segments(9, N=5, L=6)
    length = seg.length.numpy()
    pairs = draw_pairs(seg.mask, 30000, torch.Generator().manual_seed(0)).numpy()
    ends = np.r_[pairs[:, :2], pairs[:, 2:]]
    assert (ends[:, 1] < length[ends[:, 0]]).all()  # only real steps
    assert (ends[:, 1] > 0).mean() > 0.5  # offsets other than 0 are drawn
    counts = np.zeros(seg.mask.shape)
    np.add.at(counts, (ends[:, 0], ends[:, 1]), 1)
    p = 1 / length.sum()  # uniform over all valid (segment, offset)s
    expected = 60000 * p
    assert (counts[seg.mask.numpy()] > 0).all() and (counts[~seg.mask.numpy()] == 0).all()
    np.testing.assert_allclose(counts[seg.mask.numpy()], expected, rtol=5 * np.sqrt(1 / expected))


def test_tweaker_architecture_and_shapes():
    net = RewardTweaker(12)
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (12, 256),
        (256, 256),
        (256, 256),
        (256, 1),
    ]
    assert sum(isinstance(m, torch.nn.ReLU) for m in net.modules()) == 3
    assert net(torch.zeros(5, 7, 12)).shape == (5, 7)
    assert net(torch.zeros(12)).shape == ()


def _synthetic_buffer(seed: int) -> EpisodeReplayBuffer:
    """Episodes of 5..39 iid Gaussian states, true reward r(s) = w^T s + 0.3."""
    rng = np.random.default_rng(seed)
    w = np.array([1.0, -0.5, 0.25, 0.0])
    buf = EpisodeReplayBuffer(4, 1, capacity=5000)
    for _ in range(150):
        n = int(rng.integers(5, 40))
        s = rng.normal(size=(n, 4))
        for t in range(n):
            buf.add(s[t], [0.0], float(w @ s[t] + 0.3), s[t], t == n - 1, t == n - 1)
    return buf


def test_linear_tweaker_learns_a_synthetic_ranking():
    gamma = 0.95
    train, held_out = _synthetic_buffer(0), _synthetic_buffer(1)
    rng = np.random.default_rng(5)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    net = RewardTweaker(4, hidden=())  # linear r~(s) = v^T s + b
    test_segments = held_out.sample_segments(512, 20, rng)
    before = ranking_diagnostics(net, test_segments, gamma, 4096, gen)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(300):
        stats = tweaker_update(net, opt, train.sample_segments(64, 20, rng), gamma, 256, gen)
    after = ranking_diagnostics(net, test_segments, gamma, 4096, gen)
    assert after.accuracy > 0.9 and after.accuracy > before.accuracy + 0.2
    assert after.return_correlation > 0.9
    assert stats.n_pairs > 200
    # the learned direction is the true one (the last, irrelevant component stays small)
    v = net.net[0].weight.detach().numpy().ravel()
    cos = v @ np.array([1.0, -0.5, 0.25, 0.0]) / np.linalg.norm(v) / np.linalg.norm([1, -0.5, 0.25])
    assert cos > 0.98


def test_constant_and_equal_length_accuracies_of_the_ranking_stats():
    """A constant r~ ranks by suffix length only; the stats say how often that is right, and
    how r~ does on pairs of equal length, where a constant cannot separate anything."""
    from rt.deep.tweaker import ranking_loss

    # two segments of length 3 and 2 with rewards such that longer suffixes win except one
    reward = torch.tensor([[1.0, 1.0, 1.0], [5.0, 0.0, 0.0]])
    mask = torch.tensor([[True, True, True], [True, True, False]])
    r_tilde = torch.ones(2, 3)  # a constant r~ = 1
    pairs = torch.tensor([[0, 0, 1, 1],   # len 3 (R 3) vs len 1 (R 0): longer wins
                          [0, 1, 1, 0],   # len 2 (R 2) vs len 2 (R 5): equal length
                          [0, 2, 1, 0]])  # len 1 (R 1) vs len 2 (R 5): longer wins
    _, st = ranking_loss(r_tilde, reward, mask, 0.9, 3, None, pairs=pairs)
    assert st.constant_accuracy == 2 / 3  # the two unequal-length pairs
    assert st.equal_length_fraction == 1 / 3
    assert st.equal_length_accuracy == 0.0  # equal U: not a correct ranking
    assert st.accuracy == 2 / 3  # r~ = 1 IS the constant
    better = r_tilde.clone()
    better[1, 0] = 10.0  # r~ that sees the 5
    _, st2 = ranking_loss(better, reward, mask, 0.9, 3, None, pairs=pairs)
    assert st2.equal_length_accuracy == 1.0 and st2.accuracy == 1.0


# ------------------------------------------------------------- per-segment state subsample
def test_subsample_keeps_min_m_l_states_of_each_segment_with_weight_l_over_m():
    from rt.deep.tweaker import subsample_states

    seg = random_segments(3, N=20, L=12)
    g = torch.Generator().manual_seed(0)
    keep, w = subsample_states(seg.mask, 5, g)
    assert not bool((keep & ~seg.mask).any())  # only real states
    assert keep.sum(1).tolist() == seg.length.clamp(max=5).tolist()
    assert torch.allclose(w, seg.length.double().float() / seg.length.clamp(max=5).float())
    full, w1 = subsample_states(seg.mask, 12, g)  # m >= every length: all states, weight 1
    assert torch.equal(full, seg.mask) and bool((w1 == 1).all())


def test_subsampled_suffix_sums_are_unbiased_with_the_stated_variance():
    """E[U^] = U for every offset, and Var(U^) = L^2 (1 - m/L) S^2 / m (Horvitz-Thompson,
    sampling without replacement), over 20k draws. Weights 1 instead of L/m fail it."""
    from rt.deep.tweaker import subsample_states

    L, m, gamma, draws = 10, 3, 0.9, 20_000
    mask = torch.ones(draws, L, dtype=torch.bool)  # one segment, drawn `draws` times
    r = torch.linspace(-1.0, 2.0, L, dtype=torch.float64).expand(draws, L)  # r~ of the states
    U = discounted_suffix_sums(r[:1], mask[:1], gamma)[0]  # (L,) exact
    keep, w = subsample_states(mask, m, torch.Generator().manual_seed(1))
    est = discounted_suffix_sums(r * keep * w[:, None].double(), mask, gamma)
    for n in range(L - m):  # offsets with more than m states after them
        y = torch.zeros(L, dtype=torch.float64)
        y[n:] = gamma ** torch.arange(L - n, dtype=torch.float64) * r[0, n:]
        var = L**2 * (1 - m / L) * float(y.var(unbiased=True)) / m
        se = math.sqrt(var / draws)
        assert abs(float(est[:, n].mean()) - float(U[n])) < 5 * se, n
        assert abs(float(est[:, n].var()) / var - 1) < 0.05, n


def test_tweaker_update_with_a_subsample_evaluates_fewer_states():
    from rt.deep.tweaker import flops_per_row

    seg = random_segments(4, N=16, L=20, integer_rewards=False)
    seg = Segments(seg.obs.float(), seg.reward.float(), seg.length, seg.mask)
    net = RewardTweaker(seg.obs.shape[-1], (8,))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    full = tweaker_update(net, opt, seg, 0.9, 64, g)
    sub = tweaker_update(net, opt, seg, 0.9, 64, g, subsample=4)
    assert full.rows == int(seg.mask.sum())
    assert sub.rows == int(seg.length.clamp(max=4).sum()) < full.rows
    assert sub.n_pairs > 0 and math.isfinite(sub.loss)
    assert flops_per_row(3, (8,)) == 6 * (3 * 8 + 8 * 1)


@pytest.mark.parametrize("opts, match", [
    ({"subsample": 101}, "tweak_subsample=101 is larger than the segments .tweak_max_len=100"),
    ({"subsample": -1}, "tweak_subsample"),
    ({"every": 0}, "tweak_every"), ({"segments": 0}, "tweak_segments"),
])
def test_a_bad_budget_is_refused_naming_the_option(opts, match):
    from rt.deep.config import TweakerConfig

    with pytest.raises(ValueError, match=match):
        TweakerConfig(**opts)


def test_shared_states_are_evaluated_once_with_the_same_loss_and_gradient(monkeypatch):
    """Segments that share states (suffixes of one episode, as on the testbeds): r~ runs on
    the distinct states only (``stats.rows``), and the update equals the per-occurrence
    computation to rounding (the gathered rows' gradients are summed)."""
    from rt.deep import rows as rows_mod

    unique_states = rows_mod.unique_states  # (patched out below for the reference)
    torch.manual_seed(0)
    episode = torch.randn(12, 3)  # one episode of 12 states; segments are its suffixes
    starts = [0, 3, 3, 7, 0, 10]
    L = 12
    mask = torch.arange(L)[None, :] < torch.tensor([L - s for s in starts])[:, None]
    obs = torch.zeros(len(starts), L, 3)
    reward = torch.zeros(len(starts), L)
    r_ep = torch.randn(12)
    for i, s in enumerate(starts):
        obs[i, :L - s] = episode[s:]
        reward[i, :L - s] = r_ep[s:]
    segs = Segments(obs=obs, reward=reward, length=mask.sum(1), mask=mask)
    results = []
    for dedupe in (True, False):
        if not dedupe:
            monkeypatch.setattr(rows_mod, "unique_states", lambda packed: (packed, None))
        torch.manual_seed(1)
        net = RewardTweaker(3, (16, 16))
        opt = torch.optim.SGD(net.parameters(), lr=0.1)
        stats = tweaker_update(net, opt, segs, 0.9, 64, torch.Generator().manual_seed(2))
        results.append((stats, [p.detach().clone() for p in net.parameters()]))
    (a, pa), (b, pb) = results
    assert a.rows == 12 and b.rows == int(mask.sum()) == 12 + 9 + 9 + 5 + 12 + 2
    assert a.loss == pytest.approx(b.loss, rel=1e-6) and a.accuracy == b.accuracy
    for x, y in zip(pa, pb, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-7)
    # distinct rows keep their order when none repeats (no needless sort)
    rows = torch.randn(5, 3)
    same, inverse = unique_states(rows)
    assert inverse is None and same is rows
    # keys that collide (here: all equal) never merge unequal rows
    packed = torch.cat([rows, rows[[1, 3]]])
    states, inverse = unique_states(packed)
    assert states.shape == (5, 3) and torch.equal(states[inverse], packed)
    monkeypatch.setattr(rows_mod, "_row_keys", lambda p: torch.zeros(len(p), dtype=torch.int64))
    for x in (packed, rows):
        states, inverse = unique_states(x)
        assert torch.equal(x if inverse is None else states[inverse], x)
    assert unique_states(packed)[0].shape == (5, 3)
