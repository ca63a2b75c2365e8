"""The planning maths: soft value iteration against brute force, limits, stability, gradients."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from normsim.planning import (
    DeterministicTransitions,
    SolveRecord,
    SparseTransitions,
    as_transitions,
    boltzmann_log_probs,
    boltzmann_policy,
    mellowmax,
    mixed_q,
    mixed_q_T,
    soft_value_iteration,
    solve_q,
    value_iteration,
)


def tiny_mdp(seed: int = 0, S: int = 5, A: int = 3, stochastic: bool = False):
    """A random MDP with some invalid actions (pointing to themselves) and one absorbing state."""
    rng = np.random.default_rng(seed)
    valid = rng.random((S, A)) < 0.7
    valid[np.arange(S), rng.integers(0, A, S)] = True
    valid[S - 1] = False
    valid[S - 1, 0] = True  # absorbing terminal: one self-loop
    if stochastic:
        P = rng.random((S, A, S)) ** 3
        P /= P.sum(-1, keepdims=True)
    else:
        P = np.eye(S)[rng.integers(0, S, (S, A))]
    P[~valid] = np.eye(S)[np.nonzero(~valid)[0]]
    P[S - 1, 0] = np.eye(S)[S - 1]
    return P, valid


def brute_force_soft_vi(R: np.ndarray, P: np.ndarray, valid: np.ndarray, gamma: float, beta: float, sweeps: int) -> np.ndarray:
    """The definition, by plain Python loops: V(s) = (1/beta) log mean_{a valid} exp(beta Q(s, a))."""
    K, S = R.shape
    A = valid.shape[1]
    V = np.zeros((K, S))
    for _ in range(sweeps):
        new = np.zeros((K, S))
        for k in range(K):
            for s in range(S):
                qs = [R[k, s] + gamma * sum(P[s, a, t] * V[k, t] for t in range(S)) for a in range(A) if valid[s, a]]
                m = max(qs)
                new[k, s] = m + math.log(sum(math.exp(beta * (q - m)) for q in qs) / len(qs)) / beta
        V = new
    return R[:, :, None] + gamma * np.einsum("sat,kt->ksa", P, V)


def brute_force_hard_vi(R, P, valid, gamma, sweeps):
    K, S = R.shape
    V = np.zeros((K, S))
    for _ in range(sweeps):
        Q = R[:, :, None] + gamma * np.einsum("sat,kt->ksa", P, V)
        V = np.where(valid[None], Q, -np.inf).max(-1)
    return R[:, :, None] + gamma * np.einsum("sat,kt->ksa", P, V)


@pytest.mark.parametrize("stochastic", [False, True])
@pytest.mark.parametrize("beta", [0.5, 5.0, 40.0])
def test_soft_vi_equals_brute_force(stochastic: bool, beta: float) -> None:
    P, valid = tiny_mdp(1, stochastic=stochastic)
    R = np.random.default_rng(2).normal(size=(2, 5))
    gamma = 0.8
    expected = brute_force_soft_vi(R, P, valid, gamma, beta, sweeps=200)
    trans = SparseTransitions.from_dense(P) if stochastic else DeterministicTransitions(P.argmax(-1))
    for memory in (0, 1, 3):
        Q = soft_value_iteration(torch.tensor(R), trans, valid, gamma, beta, tol=1e-13, max_iter=5000, memory=memory)
        np.testing.assert_allclose(Q.numpy(), expected, rtol=0, atol=1e-9)


def test_hard_value_iteration_equals_brute_force_and_is_the_large_beta_limit() -> None:
    P, valid = tiny_mdp(3)
    R = np.random.default_rng(4).normal(size=(3, 5))
    gamma = 0.9
    hard = value_iteration(torch.tensor(R), P.argmax(-1), valid, gamma, tol=1e-13, max_iter=5000).numpy()
    np.testing.assert_allclose(hard, brute_force_hard_vi(R, P, valid, gamma, 400), atol=1e-9)
    # log-mean-exp sits between max - log(n)/beta and max, so Q is within log(A)/(beta (1 - gamma)).
    gaps = []
    for beta in (1.0, 10.0, 100.0, 1000.0):
        soft = soft_value_iteration(torch.tensor(R), P.argmax(-1), valid, gamma, beta, tol=1e-13, max_iter=5000).numpy()
        gap = np.abs(soft - hard)[:, valid].max()
        assert gap <= math.log(3) / (beta * (1 - gamma)) + 1e-9
        gaps.append(gap)
    assert all(a > b for a, b in zip(gaps, gaps[1:]))
    assert gaps[-1] < 1e-2


def test_mellowmax_properties() -> None:
    valid = torch.tensor([[True, True, True], [True, False, True]])
    Q = torch.tensor([[2.0, 2.0, 2.0], [1.0, 50.0, 1.0]], dtype=torch.float64)
    V = mellowmax(Q, valid, 5.0)
    assert torch.allclose(V, torch.tensor([2.0, 1.0], dtype=torch.float64))  # all equal -> V = Q; invalid ignored
    Q2 = torch.tensor([[0.0, 1.0, 3.0]], dtype=torch.float64)
    vals = [float(mellowmax(Q2, valid[:1], b)) for b in (0.1, 1.0, 10.0, 1000.0)]
    assert all(a < b for a, b in zip(vals, vals[1:])) and abs(vals[-1] - 3.0) < 2e-3
    assert abs(vals[0] - (0 + 1 + 3) / 3) < 0.2  # tends to the mean as beta -> 0
    pi = boltzmann_policy(Q, valid, 5.0)
    assert pi[1, 1] == 0 and torch.allclose(pi.sum(-1), torch.ones(2, dtype=torch.float64))
    logp = boltzmann_log_probs(Q, valid, 5.0)
    assert torch.isneginf(logp[1, 1]) and torch.isfinite(logp[valid]).all()


def one_state_world(A: int):
    return np.zeros((1, A), np.int64), np.ones((1, A), bool)


def chain_world(S: int = 6):
    """One action: s -> s + 1, the last state absorbing."""
    return np.minimum(np.arange(S) + 1, S - 1)[:, None], np.ones((S, 1), bool)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("beta", [0.1, 5.0, 50.0, 200.0])
def test_no_nan_or_inf_in_extreme_worlds(beta: float, dtype: torch.dtype) -> None:
    rng = np.random.default_rng(5)
    ns = np.array([[1, 0, 2, 2], [0, 2, 3, 1], [3, 3, 0, 2], [3, 3, 3, 3]])
    valid = np.array([[1, 1, 0, 1], [1, 1, 1, 0], [1, 0, 1, 1], [1, 0, 0, 0]], bool)
    worlds = [(ns, valid), one_state_world(1), one_state_world(3), chain_world()]
    for next_state, ok in worlds:
        S = next_state.shape[0]
        for scale in (1.0, 1e3, 1e6):
            R = torch.tensor(scale * rng.normal(size=(3, S)), dtype=dtype, requires_grad=True)
            rec = SolveRecord()
            Q = soft_value_iteration(R, next_state, ok, 0.95, beta, record=rec)
            assert torch.isfinite(Q).all() and rec.converged
            logp = boltzmann_log_probs(Q, torch.as_tensor(ok), beta)
            assert not torch.isnan(logp).any() and torch.isfinite(logp[:, torch.as_tensor(ok)]).all()
            loss = torch.where(torch.as_tensor(ok), logp, 0.0).sum() + Q.mean()
            loss.backward()
            assert torch.isfinite(R.grad).all()


def test_one_state_and_one_action_closed_forms() -> None:
    R = torch.tensor([[2.0], [-3.0]], dtype=torch.float64)
    Q = soft_value_iteration(R, *one_state_world(3), gamma=0.9, beta=5.0, tol=1e-14, max_iter=5000)
    np.testing.assert_allclose(Q.numpy(), (R / 0.1).unsqueeze(-1).expand(2, 1, 3).numpy(), rtol=1e-10)
    ns, ok = chain_world(4)
    R = torch.tensor([[1.0, 2.0, 3.0, 4.0]], dtype=torch.float64)
    Q = soft_value_iteration(R, ns, ok, 0.5, 7.0, tol=1e-14, max_iter=5000)[0, :, 0].numpy()
    expected = [1 + 0.5 * (2 + 0.5 * (3 + 0.5 * 8)), 2 + 0.5 * (3 + 0.5 * 8), 3 + 0.5 * 8, 8.0]
    np.testing.assert_allclose(Q, expected, rtol=1e-10)


def test_sparse_and_deterministic_transitions_give_the_same_q_and_gradient() -> None:
    rng = np.random.default_rng(6)
    S, A = 30, 4
    ns = rng.integers(0, S, (S, A))
    valid = rng.random((S, A)) < 0.8
    valid[:, 0] = True
    det = DeterministicTransitions(ns)
    sparse_variants = [det.to_sparse(), SparseTransitions.from_coo(np.arange(S * A), ns.reshape(-1), np.ones(S * A), S, A),
                       SparseTransitions.from_dense(np.eye(S)[ns])]
    W = torch.tensor(rng.normal(size=(3, S, A)))
    results = []
    for trans in [det, *sparse_variants]:
        R = (torch.tensor(rng.normal(size=(3, S))) if not results else results[0][2].clone()).requires_grad_(True)
        Q = soft_value_iteration(R, trans, valid, 0.9, 3.0, tol=1e-12)
        (Q * W).sum().backward()
        results.append((Q.detach(), R.grad.clone(), R.detach().clone()))
    for Q, g, _ in results[1:]:
        torch.testing.assert_close(Q, results[0][0], rtol=0, atol=1e-9)
        torch.testing.assert_close(g, results[0][1], rtol=0, atol=1e-9)
    # The adjoint pair is consistent: <expect(V), W> = <V, expect_T(W)>.
    V = torch.tensor(rng.normal(size=(3, S)))
    for trans in [det, *sparse_variants]:
        lhs = (trans.expect(V) * W).sum()
        rhs = (V * trans.expect_T(W)).sum()
        assert abs(float(lhs - rhs)) < 1e-9


def test_sparse_transitions_reject_bad_rows() -> None:
    with pytest.raises(ValueError, match="sum to 1"):
        SparseTransitions.from_coo([0, 1], [0, 0], [0.5, 1.0], 1, 2)
    with pytest.raises(ValueError, match=">= 0"):
        SparseTransitions.from_coo([0, 0, 1], [0, 1, 1], [1.5, -0.5, 1.0], 2, 1)
    with pytest.raises(TypeError):
        as_transitions(np.eye(3))


def finite_difference(f, x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    g = torch.zeros_like(x)
    flat = x.view(-1)
    for i in range(flat.numel()):
        old = float(flat[i])
        flat[i] = old + eps
        up = float(f(x))
        flat[i] = old - eps
        down = float(f(x))
        flat[i] = old
        g.view(-1)[i] = (up - down) / (2 * eps)
    return g


@pytest.mark.parametrize("stochastic", [False, True])
@pytest.mark.parametrize("memory,newton", [(0, False), (1, False), (4, False), (1, True)])
def test_gradient_matches_finite_differences(stochastic: bool, memory: int, newton: bool) -> None:
    P, valid = tiny_mdp(7, S=6, A=3, stochastic=stochastic)
    trans = SparseTransitions.from_dense(P) if stochastic else DeterministicTransitions(P.argmax(-1))
    rng = np.random.default_rng(8)
    R0 = torch.tensor(rng.normal(size=(2, 6)))
    actions = torch.tensor(rng.integers(0, 3, 12))
    states = torch.tensor(rng.integers(0, 6, 12))
    ok = valid[states.numpy(), actions.numpy()]
    states, actions = states[torch.as_tensor(ok)], actions[torch.as_tensor(ok)]
    w = torch.softmax(torch.tensor(rng.normal(size=(len(states), 2))), -1)
    v = torch.as_tensor(valid)

    def loglik(R: torch.Tensor) -> torch.Tensor:  # the CNIRL likelihood shape: mixture, Boltzmann, log-probs
        Q = soft_value_iteration(R, trans, valid, 0.85, 4.0, tol=1e-13, max_iter=5000, memory=memory, newton=newton)
        return boltzmann_log_probs(mixed_q(Q, states, w), v[states], 4.0).gather(1, actions[:, None]).sum()

    R = R0.clone().requires_grad_(True)
    loglik(R).backward()
    with torch.no_grad():
        fd = finite_difference(loglik, R0.clone())
    # FD noise is ~1e-7 here (solves to 1e-13, eps 1e-6); a wrong gradient is off by far more.
    torch.testing.assert_close(R.grad, fd, rtol=1e-5, atol=1e-6)


def grid_world(width: int = 7):
    """A width x width grid, actions stay/up/down/left/right, walls as self-loops (a band of ``width``)."""
    S = width * width
    x, y = np.arange(S) % width, np.arange(S) // width
    ns = np.stack([np.arange(S), np.where(y > 0, np.arange(S) - width, np.arange(S)),
                   np.where(y < width - 1, np.arange(S) + width, np.arange(S)),
                   np.where(x > 0, np.arange(S) - 1, np.arange(S)), np.where(x < width - 1, np.arange(S) + 1, np.arange(S))], 1)
    return ns, np.ones((S, 5), bool)


@pytest.mark.parametrize("beta", [0.1, 5.0, 200.0])
@pytest.mark.parametrize("scale", [1.0, 1e6])
def test_newton_gives_the_same_q_and_gradient_as_sweeps(beta: float, scale: float) -> None:
    rng = np.random.default_rng(11)
    ns, valid = grid_world()
    P, tiny_valid = tiny_mdp(12, S=8, A=3, stochastic=True)
    worlds = [(DeterministicTransitions(ns), valid), (DeterministicTransitions(ns).to_sparse(), valid),
              (SparseTransitions.from_dense(P), tiny_valid),
              (DeterministicTransitions(rng.integers(0, 60, (60, 4))), np.ones((60, 4), bool))]  # wide band: sweeps only
    for trans, ok in worlds:
        R0 = torch.tensor(scale * rng.normal(size=(3, trans.n_states)))
        W = torch.tensor(rng.normal(size=(3, trans.n_states, trans.n_actions)))
        out = []
        for newton in (False, True):
            R = R0.clone().requires_grad_(True)
            rec = SolveRecord()
            Q = soft_value_iteration(R, trans, ok, 0.95, beta, tol=1e-12, max_iter=5000, record=rec, newton=newton)
            (Q * W).sum().backward()
            assert rec.converged and rec.adjoint_converged and torch.isfinite(Q).all() and torch.isfinite(R.grad).all()
            out.append((Q.detach(), R.grad, rec))
        (Q_s, g_s, _), (Q_n, g_n, rec_n) = out
        torch.testing.assert_close(Q_n, Q_s, rtol=1e-9, atol=1e-9 * scale)
        torch.testing.assert_close(g_n, g_s, rtol=1e-7, atol=1e-7)
        if trans.n_states != 60 and beta <= 5.0:  # the band LU did the work: the sweeps only confirm it
            assert rec_n.sweeps <= 2 and rec_n.adjoint_sweeps <= 2


def test_band_lu_solves_both_ways_and_never_pivots() -> None:
    """The Newton solver factors the transpose of I - gamma Pi P, diagonally dominant by columns:
    its LU needs no row swaps (so no fill past the band), and solves A x = r and A^T y = r."""
    from normsim.planning import _band_system

    rng = np.random.default_rng(5)
    ns, valid = grid_world()
    trans = DeterministicTransitions(ns)
    system = _band_system(trans)
    K, S, A = 3, trans.n_states, trans.n_actions
    gpi = 0.95 * torch.softmax(torch.tensor(3 * rng.normal(size=(K, A, S))), dim=1)  # [K, A, S], gamma * pi
    dense = torch.eye(S, dtype=torch.float64).repeat(K, 1, 1)
    for a in range(A):  # A[k, s, next(s, a)] -= gamma pi(a | s)
        dense[:, torch.arange(S), torch.as_tensor(ns[:, a])] -= gpi[:, a, :]
    factor = system.factor(gpi)
    assert np.array_equal(factor[1], np.arange(K * S))  # no row ever swapped
    r = torch.tensor(rng.normal(size=(K, S)))
    x, y = system.solve(factor, r), system.solve(factor, r, transpose=True)
    torch.testing.assert_close(torch.einsum("kst,kt->ks", dense, x), r, rtol=0, atol=1e-12)
    torch.testing.assert_close(torch.einsum("kts,kt->ks", dense, y), r, rtol=0, atol=1e-12)


def test_warm_start_gives_the_same_answer_in_fewer_iterations() -> None:
    ns, valid = DeterministicTransitions(np.random.default_rng(9).integers(0, 40, (40, 5))), np.ones((40, 5), bool)
    R = torch.tensor(np.random.default_rng(10).normal(size=(4, 40)))
    cold = SolveRecord()
    Q = soft_value_iteration(R, ns, valid, 0.95, 5.0, record=cold, tol=1e-10)
    warm = SolveRecord()
    Q2 = soft_value_iteration(R + 1e-3, ns, valid, 0.95, 5.0, init=cold.V, record=warm, tol=1e-10)
    Q3 = soft_value_iteration(R + 1e-3, ns, valid, 0.95, 5.0, tol=1e-10)
    assert warm.sweeps < cold.sweeps
    torch.testing.assert_close(Q2, Q3, rtol=0, atol=1e-7)
    assert torch.allclose(Q, Q3 - 1e-3 / 0.05, atol=1e-6)  # a constant reward shift shifts Q by c / (1 - gamma)


def test_scale_aware_tolerance_and_cap() -> None:
    ns, valid = chain_world(8)
    for scale in (1e-3, 1.0, 1e6):
        rec = SolveRecord()
        soft_value_iteration(torch.full((1, 8), scale, dtype=torch.float64), ns, valid, 0.95, 5.0, record=rec, memory=0)
        assert rec.converged and rec.sweeps < 1000  # same number of sweeps whatever the scale
    rec = SolveRecord()
    soft_value_iteration(torch.ones(1, 8, dtype=torch.float64), ns, valid, 0.95, 5.0, tol=1e-12, max_iter=7, record=rec, memory=0)
    assert rec.sweeps == 7 and not rec.converged


def test_mixed_q_layouts_agree() -> None:
    rng = np.random.default_rng(11)
    Q = torch.tensor(rng.normal(size=(3, 7, 4)))
    states = torch.tensor(rng.integers(0, 7, 9))
    w = torch.tensor(rng.random((9, 3)))
    expected = torch.einsum("bk,kba->ba", w, Q[:, states, :])
    torch.testing.assert_close(mixed_q(Q, states, w), expected)
    torch.testing.assert_close(mixed_q_T(Q, states, w.T), expected.T)


def test_solve_q_numpy_convenience() -> None:
    class MDP:  # the TabularMDP fields solve_q reads
        next_state, valid = chain_world(5)
        gamma = 0.9

    Q = solve_q(MDP, np.array([[0, 0, 0, 0, 1.0]]), beta=5.0)
    assert Q.shape == (1, 5, 1) and Q.dtype == np.float64
    np.testing.assert_allclose(Q[0, -1, 0], 10.0, rtol=1e-6)


def test_argument_errors() -> None:
    ns, valid = chain_world(3)
    R = torch.zeros(1, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="gamma"):
        soft_value_iteration(R, ns, valid, 1.0, 5.0)
    with pytest.raises(ValueError, match="beta"):
        soft_value_iteration(R, ns, valid, 0.9, 0.0)
    with pytest.raises(ValueError, match="shapes"):
        soft_value_iteration(torch.zeros(1, 4, dtype=torch.float64), ns, valid, 0.9, 5.0)
    with pytest.raises(ValueError, match="valid action"):
        soft_value_iteration(R, ns, np.zeros((3, 1), bool), 0.9, 5.0)
    with pytest.raises(ValueError, match="finite"):
        soft_value_iteration(torch.tensor([[0.0, float("nan"), 0.0]]), ns, valid, 0.9, 5.0)
