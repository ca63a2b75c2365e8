"""The baselines on the context-augmented MDP: its transitions against brute force, the budget
guard, each learner recovering a known reward on a tiny MDP, exact resume, the CLI path."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from normsim.cli import main
from normsim.demos import Demonstrations
from normsim.errors import NormsimError
from normsim.learners import available_learners, get_learner
from normsim.learners.augmented import AugmentedMDP, ContextModel, estimate_context_model
from normsim.learners.birl import BIRL
from normsim.learners.maxent import MaxEntIRL
from normsim.learners.mlirl import MLIRL
from normsim.planning import boltzmann_policy, soft_value_iteration
from normsim.worlds import make_world
from normsim.core.problem import LearningProblem, RewardSpec, TabularMDP

BASELINES = ("mlirl", "maxent", "birl")
MOVES = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (0, 0)])


# --- a tiny problem: 3 x 3 grid, goal (2, 2), one guest at (0, 2) with a binary "wants" -------


def tiny_problem(size: int = 3, gamma: float = 0.9, beta: float = 5.0) -> LearningProblem:
    ys, xs = np.divmod(np.arange(size * size), size)
    cells = np.stack([xs, ys], 1)
    target = cells[:, None] + MOVES[None]
    inside = ((target >= 0) & (target < size)).all(-1)
    next_state = np.where(inside, target[..., 1] * size + target[..., 0], np.arange(size * size)[:, None])
    goal, guest = size * size - 1, (size - 1) * size
    terminal = np.zeros(size * size, bool)
    terminal[goal] = True
    valid = inside.copy()
    next_state[goal] = goal
    valid[goal] = False
    valid[goal, 4] = True
    features = np.zeros((size * size, 2))
    features[goal, 0] = features[guest, 1] = 1.0
    mdp = TabularMDP(next_state, valid, features, ("at_goal", "at_guest[0]"), cells, terminal, 0, gamma,
                     ("right", "left", "up", "down", "stay"))
    reached = np.zeros((1, size * size), bool)
    reached[0, guest] = True
    rewards = (RewardSpec("domain"), RewardSpec("serve[0]", "serve", 0, "obligation"), RewardSpec("avoid[0]", "avoid", 0, "prohibition"))
    return LearningProblem(mdp=mdp, rewards=rewards, beta=beta, context_size=1, activation_size=1,
                           activation_features=lambda s, c: np.asarray(c, np.float32), feature_entities=(None, 0),
                           entity_reached=reached, context_names=("wants",))


# True context dynamics P[reached, v, v']: the guest's "wants" flips at random, whatever the robot
# does (a guest who stopped wanting on being served would land every help in (guest, 0), the
# state of a disturbance, and no reward on S x C could tell them apart).
TRUE_P = np.array([[[0.8, 0.2], [0.2, 0.8]], [[0.8, 0.2], [0.2, 0.8]]])
# True reward per context: goal +1; the guest's spot -2 when it does not want, +2 when it does.
TRUE_THETA = np.array([[1.0, -2.0], [1.0, 2.0]])


def true_model() -> ContextModel:
    return ContextModel(np.array([[0.0], [1.0]], np.float32), TRUE_P[None].copy(), np.zeros((1, 2, 2, 2), np.int64))


def dense_transitions(problem: LearningProblem, model: ContextModel) -> np.ndarray:
    """Brute force: P[(s, c), a, (s', c')] by explicit loops (tiny problems only)."""
    mdp, C = problem.mdp, model.n_contexts
    digits = [np.unravel_index(c, (model.n_values,) * model.n_entities) for c in range(C)]
    P = np.zeros((mdp.n_states * C, mdp.n_actions, mdp.n_states * C))
    for s in range(mdp.n_states):
        for c in range(C):
            for a in range(mdp.n_actions):
                if mdp.terminal[s]:
                    P[s * C + c, a, s * C + c] = 1.0
                    continue
                s2 = mdp.next_state[s, a]
                for c2 in range(C):
                    p = 1.0
                    for i in range(model.n_entities):
                        p *= model.transitions[i, int(problem.entity_reached[i, s2]), digits[c][i], digits[c2][i]]
                    P[s * C + c, a, s2 * C + c2] = p
    return P


def dense_hard_q(P: np.ndarray, R: np.ndarray, valid: np.ndarray, gamma: float) -> np.ndarray:
    """Brute-force value iteration in numpy (no planning module), to convergence."""
    V = np.zeros(len(R))
    for _ in range(5000):
        Q = R[:, None] + gamma * P @ V
        V_new = np.where(valid, Q, -np.inf).max(1)
        if np.abs(V_new - V).max() < 1e-12:
            break
        V = V_new
    return R[:, None] + gamma * P @ V


def sample_demos(problem: LearningProblem, episodes: int, steps: int, seed: int) -> Demonstrations:
    """Episodes of the Boltzmann-soft-optimal policy of TRUE_THETA under the true dynamics,
    from random starts (cell and context), vectorised over episodes."""
    rng = np.random.default_rng(seed)
    aug = AugmentedMDP(problem, true_model())
    R = torch.as_tensor(aug.reward(torch.as_tensor(TRUE_THETA)).numpy())[None]
    Q = soft_value_iteration(R, aug.transitions, aug.valid_tensor, problem.mdp.gamma, problem.beta, tol=1e-10)[0]
    pi = boltzmann_policy(Q, aug.valid_tensor, problem.beta).numpy()
    mdp = problem.mdp
    s = rng.choice(np.flatnonzero(~mdp.terminal), episodes)
    c = rng.integers(0, 2, episodes)
    alive = np.ones(episodes, bool)
    rows = []
    for t in range(steps):
        x = s * 2 + c
        cdf = pi[x].cumsum(1)
        a = np.minimum((cdf < rng.random((episodes, 1))).sum(1), 4)
        rows.append((np.flatnonzero(alive), s[alive], c[alive], a[alive]))
        s2 = mdp.next_state[s, a]
        r = problem.entity_reached[0, s2].astype(int)
        c = (rng.random(episodes) < TRUE_P[r, c, 1]).astype(int)
        s = s2
        alive &= ~mdp.terminal[s]
        if not alive.any():
            break
    episode = np.concatenate([r[0] for r in rows])
    order = np.argsort(episode, kind="stable")  # episode-major, time order kept
    states = np.concatenate([r[1] for r in rows])[order]
    contexts = np.concatenate([r[2] for r in rows])[order].astype(np.float32)[:, None]
    actions = np.concatenate([r[3] for r in rows])[order]
    lengths = np.bincount(episode, minlength=episodes)
    return Demonstrations(np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64), states.astype(np.int64),
                          contexts, actions.astype(np.int64))


@pytest.fixture(scope="module")
def tiny():
    problem = tiny_problem()
    return problem, sample_demos(problem, episodes=400, steps=12, seed=0)


@pytest.fixture(scope="module")
def worlds():
    out = {}
    for name in ("cocktail_party", "marathon"):
        world = make_world(name, objects=2)
        from normsim.evaluation.rollout import rollout

        out[name] = (world, rollout(world, episodes=8, seed=0, record=True).demos)
    return out


# --- the augmented MDP ------------------------------------------------------------------------


def test_context_model_counts_and_values(tiny):
    problem, demos = tiny
    model = estimate_context_model(problem, demos)
    assert model.values.tolist() == [[0.0], [1.0]] and model.n_contexts == 2
    np.testing.assert_allclose(model.transitions.sum(-1), 1.0)
    # Hand count of (v, reached(s_{t+1}), v') over consecutive steps inside episodes.
    counts = np.zeros((2, 2, 2), int)
    for e in range(demos.n_episodes):
        for t in range(demos.offsets[e], demos.offsets[e + 1] - 1):
            r = int(problem.entity_reached[0, demos.states[t + 1]])
            counts[r, int(demos.contexts[t, 0]), int(demos.contexts[t + 1, 0])] += 1
    assert (model.counts[0] == counts).all()
    # Enough data: the estimate is close to the truth where it was observed often.
    assert abs(model.transitions[0, 0, 0, 1] - TRUE_P[0, 0, 1]) < 0.05
    assert abs(model.transitions[0, 0, 1, 1] - TRUE_P[0, 1, 1]) < 0.05


def test_index_round_trip_and_nearest_value(worlds):
    world, demos = worlds["marathon"]
    aug = AugmentedMDP.build(world.problem(), demos)
    assert aug.model.n_values == 3 and aug.n_contexts == 9
    x = aug.index(demos.states, demos.contexts)
    cells, c = aug.split(x)
    assert (cells == demos.states).all()
    np.testing.assert_array_equal(aug.model.context_vectors(c), demos.contexts)
    odd = np.array([[0.9, 0.1, 0.0, 0.0]], np.float32)  # not a value: nearest is (1, 0)
    assert aug.model.context_vectors(aug.split(aug.index([0], odd))[1]).tolist() == [[1.0, 0.0, 0.0, 0.0]]


def test_transitions_match_brute_force(tiny):
    problem, demos = tiny
    aug = AugmentedMDP.build(problem, demos)
    P = dense_transitions(problem, aug.model)  # [X, A, X]
    V = torch.randn(3, aug.n_states, dtype=torch.float64)
    W = torch.randn(3, aug.n_states, aug.n_actions, dtype=torch.float64)
    want_e = np.einsum("xay,ky->kxa", P, V.numpy())
    want_t = np.einsum("xay,kxa->ky", P, W.numpy())
    for trans in (aug.sparse_transitions(), aug.factored_transitions()):
        np.testing.assert_allclose(trans.expect(V).numpy(), want_e, atol=1e-12)
        np.testing.assert_allclose(trans.expect_T(W).numpy(), want_t, atol=1e-12)
    rows, cols, probs = aug.coo()
    assert len(rows) == aug.n_entries() == int((P > 0).sum())
    np.testing.assert_allclose(aug.scipy_matrix().toarray(), P.reshape(-1, aug.n_states), atol=1e-15)


@pytest.mark.parametrize("name", ["cocktail_party", "marathon"])
def test_sparse_and_factored_agree_on_worlds(worlds, name):
    world, demos = worlds[name]
    aug = AugmentedMDP.build(world.problem(), demos)
    sparse, factored = aug.sparse_transitions(), aug.factored_transitions()
    V = torch.randn(2, aug.n_states, dtype=torch.float64)
    W = torch.randn(2, aug.n_states, aug.n_actions, dtype=torch.float64)
    torch.testing.assert_close(sparse.expect(V), factored.expect(V), atol=1e-12, rtol=0)
    torch.testing.assert_close(sparse.expect_T(W), factored.expect_T(W), atol=1e-12, rtol=0)
    assert sparse.matrix._nnz() == aug.n_entries()
    # rows of valid actions are distributions
    ones = torch.ones(1, aug.n_states, dtype=torch.float64)
    torch.testing.assert_close(factored.expect(ones)[0], torch.ones(aug.n_states, aug.n_actions, dtype=torch.float64))


def test_budget_guard_refuses_with_the_size(worlds):
    world, demos = worlds["cocktail_party"]
    with pytest.raises(NormsimError, match=r"900 augmented states > max_states 100"):
        AugmentedMDP.build(world.problem(), demos, max_states=100)
    with pytest.raises(NormsimError, match=r"transition entries, about .* GiB > max_bytes"):
        AugmentedMDP.build(world.problem(), demos, max_bytes=1000)
    learner = MLIRL(world.problem(), max_states=100)
    with pytest.raises(NormsimError, match="max_states"):
        learner.setup(demos)


def test_features_are_one_linear_reward_per_context(tiny):
    problem, demos = tiny
    aug = AugmentedMDP.build(problem, demos)
    theta = torch.as_tensor(TRUE_THETA)
    R = aug.reward(theta).numpy().reshape(aug.n_cells, aug.n_contexts)
    np.testing.assert_allclose(R, problem.mdp.features @ TRUE_THETA.T)
    w = torch.rand(aug.n_states, dtype=torch.float64)
    phi_aug = np.einsum("sd,ce->scde", problem.mdp.features, np.eye(2)).reshape(aug.n_states, 2, 2)  # [x, d, c]
    want = np.einsum("x,xdc->cd", w.numpy(), phi_aug)
    np.testing.assert_allclose(aug.feature_expectations(w).numpy(), want)


# --- recovery of a known reward -----------------------------------------------------------------

RECOVERY = {
    "mlirl": (MLIRL, {"lr": 0.1}, 150),
    "maxent": (MaxEntIRL, {"lr": 0.1}, 150),
    "birl": (BIRL, {"proposals_per_step": 10}, 60),  # defaults: delta 0.5, r_max 4, a random start
}


@pytest.mark.parametrize("name", list(RECOVERY))
def test_recovers_the_optimal_policy_of_a_known_reward(tiny, name):
    """The learned reward, planned (by brute-force value iteration) under the true dynamics,
    gives the true reward's optimal action wherever that one is clear."""
    problem, demos = tiny
    cls, hyper, iterations = RECOVERY[name]
    learner = cls(problem, seed=0, **hyper)
    learner.setup(demos)
    first = learner.train_step()["log_likelihood"]
    for _ in range(iterations - 1):
        last = learner.train_step()["log_likelihood"]
    assert last > first
    aug = learner.aug
    P = dense_transitions(problem, true_model())
    valid = aug.valid
    true_q = dense_hard_q(P, (problem.mdp.features @ TRUE_THETA.T).reshape(-1), valid, problem.mdp.gamma)
    w = learner.reward_weights()
    learned_q = dense_hard_q(P, (problem.mdp.features @ w.T).reshape(-1), valid, problem.mdp.gamma)
    masked = np.where(valid, true_q, -np.inf)
    top2 = np.sort(masked, 1)[:, -2:]
    clear = (~aug.terminal) & (top2[:, 1] - top2[:, 0] > 0.2)
    agree = np.where(valid, learned_q, -np.inf).argmax(1) == masked.argmax(1)
    assert clear.sum() >= 8
    assert agree[clear].mean() >= 0.9, (name, agree[clear].mean(), w)
    # and the reward itself up to its invariances (scale; MaxEnt's finite horizon also reweights the
    # absorbing goal): the goal pays in both contexts, and the guest's spot is better while the guest
    # wants than while it does not, by a margin comparable to the goal's weight
    assert (w[:, 0] > 0).all(), w
    assert w[1, 1] - w[0, 1] > 0.5 * w[:, 0].mean(), w


# --- the Learner contract ------------------------------------------------------------------------


def test_registered_with_descriptions():
    learners = available_learners()
    for name in BASELINES + ("cnirl",):
        assert name in learners and learners[name].description
    assert get_learner("birl") is BIRL and get_learner("maxent") is MaxEntIRL and get_learner("mlirl") is MLIRL


def _round_trip(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("name", BASELINES)
def test_exact_resume_and_acting_without_demos(tiny, name):
    problem, demos = tiny
    cls = get_learner(name)
    hyper = {"proposals_per_step": 3} if name == "birl" else {}
    straight = cls(problem, seed=5, **hyper)
    straight.setup(demos)
    for _ in range(3):
        straight.train_step()
    state = _round_trip(straight.state_dict())
    tail = [straight.train_step() for _ in range(3)]

    resumed = cls(problem, seed=5, **hyper)
    resumed.setup(demos)
    resumed.load_state_dict(state)
    assert resumed.iteration == 3
    assert [resumed.train_step() for _ in range(3)] == tail
    np.testing.assert_array_equal(resumed.reward_weights(), straight.reward_weights())

    # A loaded learner acts without demonstrations (the context model travels in the state).
    bare = cls(problem, seed=5, **hyper)
    bare.load_state_dict(_round_trip(straight.state_dict()))
    states = np.arange(problem.mdp.n_states)
    contexts = np.tile([[0.0], [1.0]], (5, 1))[: len(states)].astype(np.float32)
    p = bare.action_probabilities(states, contexts)
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert (p[~problem.mdp.valid] == 0).all()
    np.testing.assert_allclose(p, straight.action_probabilities(states, contexts), atol=1e-9)
    with pytest.raises(NotImplementedError):
        bare.activations(states, contexts)
    with pytest.raises(NotImplementedError):
        bare.rewards()
    assert bare.context_rewards().shape == (2, problem.mdp.n_states)


def test_refuses_other_hyperparameters_and_bad_values(tiny):
    problem, demos = tiny
    learner = MLIRL(problem, lr=0.1)
    learner.setup(demos)
    learner.train_step()
    with pytest.raises(ValueError, match="lr"):
        MLIRL(problem, lr=0.2).load_state_dict(learner.state_dict())
    with pytest.raises(ValueError):
        BIRL(problem, prior="flat")
    with pytest.raises(ValueError):
        MLIRL(problem, representation="dense")
    with pytest.raises(TypeError):
        MaxEntIRL(problem, no_such_thing=1)


def test_birl_gaussian_prior_and_mean_estimate(tiny):
    problem, demos = tiny
    learner = BIRL(problem, seed=1, prior="gaussian", prior_std=1.0, estimate="mean", proposals_per_step=5)
    learner.setup(demos)
    stats = [learner.train_step() for _ in range(4)]
    assert all(np.isfinite(s["log_posterior"]) for s in stats)
    assert learner.samples == 20
    np.testing.assert_allclose(learner.reward_weights(), learner.delta * learner.sum_z / learner.samples)
    p = learner.action_probabilities(demos.states[:10], demos.contexts[:10])
    np.testing.assert_allclose(p.sum(1), 1.0)


def test_maxent_visitation_is_a_distribution_per_step(tiny):
    problem, demos = tiny
    learner = MaxEntIRL(problem)
    learner.setup(demos)
    pi = boltzmann_policy(learner._policy_q(), learner.aug.valid_tensor, learner.beta)
    mu = learner.expected_visitation(pi)
    # undiscounted: one unit of mass per step of the horizon (absorbing cells keep theirs)
    assert abs(float(mu.sum()) - learner.horizon) < 1e-9
    # the empirical side, by brute force: each episode's steps, plus its stay on the goal until the horizon
    H, C = learner.horizon, learner.aug.n_contexts
    want = np.zeros((C, problem.mdp.n_features))
    for e in range(demos.n_episodes):
        steps = range(demos.offsets[e], demos.offsets[e + 1])
        for t in steps:
            want[int(demos.contexts[t, 0])] += problem.mdp.features[demos.states[t]]
        last = steps[-1]
        arrival = problem.mdp.next_state[demos.states[last], demos.actions[last]]
        if problem.mdp.terminal[arrival]:
            want[int(demos.contexts[last, 0])] += (H - len(steps)) * problem.mdp.features[arrival]
    np.testing.assert_allclose(learner._empirical.numpy(), want / demos.n_episodes, atol=1e-12)


@pytest.mark.parametrize("name", BASELINES)
def test_cli_train_then_evaluate(tmp_path, capsys, name):
    demos, model = tmp_path / "demos.npz", tmp_path / "model"
    assert main(["demos", "cocktail_party", "--objects", "1", "--episodes", "6", "--out", str(demos)]) == 0
    code = main(["train", "cocktail_party", "--objects", "1", "--demos", str(demos), "--learner", name,
                 "--iterations", "2", "--out", str(model), "--eval-every", "2", "--eval-episodes", "2"])
    assert code == 0
    rows = [json.loads(line) for line in (model / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2] and "help_rate" in rows[1]
    capsys.readouterr()
    code = main(["evaluate", "cocktail_party", "--objects", "1", "--model", str(model), "--episodes", "2", "--json"])
    out = capsys.readouterr().out
    assert code == 0 and json.loads(out)["iterations"] == 2
