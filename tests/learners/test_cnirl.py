"""CNIRL: exact gradients, learning the generating model, determinism, resume, the registry."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from normsim.learners import Learner, available_learners, get_learner
from normsim.learners.cnirl import CNIRL
from normsim.planning import boltzmann_log_probs, mixed_q

from normsim.testing import make_synthetic


@pytest.fixture(scope="module")
def small():
    return make_synthetic(size=5, n_guests=2, n_episodes=15, max_steps=15, seed=3)


@pytest.fixture(scope="module")
def party():
    return make_synthetic(size=6, n_guests=2, n_episodes=120, max_steps=25, seed=0)


def parameters(learner: CNIRL) -> list[torch.Tensor]:
    return [learner.theta, *learner.alpha.parameters()]


# eps 1e-5: the solves converge to ~1e-14, so the differences carry ~1e-9 of noise, under the 1e-5 bar
# on gradients of ~1e-3 (1e-6 gave ~1e-8).
def finite_difference(f, p: torch.Tensor, indices: list[int], eps: float = 1e-5) -> np.ndarray:
    out = []
    flat = p.data.view(-1)
    for i in indices:
        old = float(flat[i])
        flat[i] = old + eps
        up = float(f())
        flat[i] = old - eps
        down = float(f())
        flat[i] = old
        out.append((up - down) / (2 * eps))
    return np.array(out)


def check_gradient(learner: CNIRL, objective, per_layer: int = 8) -> float:
    """Largest relative error of autograd's gradient of ``objective`` against central differences,
    over every theta entry and a sample of the network's entries in every layer."""
    for p in parameters(learner):
        p.grad = None
    objective().backward()
    rng = np.random.default_rng(0)
    worst = 0.0
    with torch.no_grad():
        for p in parameters(learner):
            n = p.numel()
            idx = list(range(n)) if n <= 12 else sorted(rng.choice(n, per_layer, replace=False).tolist())
            fd = finite_difference(objective, p, idx)
            an = p.grad.view(-1)[idx].numpy()
            scale = max(np.abs(fd).max(), 1e-3)
            worst = max(worst, float(np.abs(an - fd).max() / scale))
    return worst


@pytest.mark.parametrize("activation", ["joint", "per_entity"])
def test_loglik_gradient_matches_finite_differences(small, activation) -> None:
    learner = CNIRL(small.problem, seed=1, dtype="float64", theta_init=0.5, activation=activation)
    learner.setup(small.demos)
    for _ in range(3):  # off the initial point, so every term is active
        learner.train_step()
    assert check_gradient(learner, lambda: learner.objective(tol=1e-13)) < 1e-5


def test_gradient_check_catches_a_detached_log_partition(small) -> None:
    """The published code built the log-partition from a detached tensor: its alpha
    gradient was wrong. The check above must reject such a gradient."""
    learner = CNIRL(small.problem, seed=1, dtype="float64", theta_init=0.5)
    learner.setup(small.demos)
    d = learner._demos

    def buggy() -> torch.Tensor:
        from normsim.planning import masked_logits, mixed_q_T

        Q = learner._solve(learner._record, None, None, 1e-13)
        logits = masked_logits(mixed_q_T(Q, d["states"], learner._activation_T(d["inputs_T"]), d["index"]), d["valid_T"], learner.beta)
        log_p = logits - torch.logsumexp(logits, 0, keepdim=True).detach()  # the bug
        return (torch.where(d["valid_T"], log_p, 0.0) * d["weights_T"]).sum()

    with torch.no_grad():  # the buggy function has the right value, only its gradient is wrong
        assert abs(float(buggy()) - float(learner.objective(tol=1e-13))) < 1e-10
    assert check_gradient(learner, buggy, per_layer=3) > 1e-2


def test_deduplicated_likelihood_equals_the_per_step_sum(small) -> None:
    learner = CNIRL(small.problem, seed=2, dtype="float64")
    learner.setup(small.demos)
    d, mdp = small.demos, small.problem.mdp
    with torch.no_grad():
        fast = float(learner.objective(tol=1e-12))
        Q = learner._solve(type(learner._record)(), None, None, 1e-12)
        w = torch.as_tensor(learner.activations(d.states, d.contexts))
        s = torch.as_tensor(d.states)
        logp = boltzmann_log_probs(mixed_q(Q, s, w), torch.as_tensor(mdp.valid)[s], learner.beta)
        slow = float(logp.gather(1, torch.as_tensor(d.actions)[:, None]).mean())
    assert abs(fast - slow) < 1e-10
    p = learner.action_probabilities(d.states, d.contexts)
    assert np.allclose(np.log(p[np.arange(d.n_steps), d.actions]).mean(), slow, atol=1e-10)


def kl_to_truth(learner: CNIRL, truth, states, contexts) -> float:
    p_true = truth.true_action_probabilities(states, contexts)
    p = learner.action_probabilities(states, contexts)
    mask = p_true > 0
    return float((p_true[mask] * (np.log(p_true[mask]) - np.log(p[mask]))).sum() / len(states))


@pytest.mark.parametrize("activation", ["joint", "per_entity"])
def test_learns_the_generating_model(party, activation) -> None:
    held_out = make_synthetic(size=6, n_guests=2, n_episodes=60, max_steps=25, seed=99).demos
    learner = CNIRL(party.problem, seed=0, activation=activation)
    learner.setup(party.demos)
    kl0 = kl_to_truth(learner, party, held_out.states, held_out.contexts)
    logs = [learner.train_step()["log_likelihood"] for _ in range(120)]
    kl = kl_to_truth(learner, party, held_out.states, held_out.contexts)
    true_ll = np.log(party.true_action_probabilities(party.demos.states, party.demos.contexts)[
        np.arange(party.demos.n_steps), party.demos.actions]).mean()
    assert logs[-1] > logs[0] + 0.5 and logs[-1] > true_ll - 0.05  # near the generating model's own fit
    assert np.mean(np.diff(logs[-20:]) > -1e-3) > 0.9  # still rising (or flat), not oscillating
    assert kl0 > 0.5 and kl < 0.05 * kl0 and kl < 0.03, (kl0, kl)
    # the most likely action agrees with the generating expert's on held-out steps
    agree = (learner.action_probabilities(held_out.states, held_out.contexts).argmax(1)
             == party.true_action_probabilities(held_out.states, held_out.contexts).argmax(1)).mean()
    assert agree > 0.95


def test_same_seed_same_parameters(small) -> None:
    def run(seed: int) -> list[torch.Tensor]:
        learner = CNIRL(small.problem, seed=seed)
        learner.setup(small.demos)
        for _ in range(5):
            learner.train_step()
        return [p.detach().clone() for p in parameters(learner)]

    a, b, c = run(4), run(4), run(5)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not all(torch.equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("activation", ["joint", "per_entity"])
def test_exact_resume_and_reading_does_not_disturb_training(small, activation) -> None:
    d = small.demos
    straight = CNIRL(small.problem, seed=6, activation=activation)
    straight.setup(d)
    for _ in range(6):
        straight.train_step()

    first = CNIRL(small.problem, seed=6, activation=activation)
    first.setup(d)
    for _ in range(3):
        first.train_step()
        first.action_probabilities(d.states, d.contexts)  # evaluation between steps changes nothing
    state = first.state_dict()
    second = CNIRL(small.problem, seed=123, activation=activation)  # the seed comes back from the state
    second.setup(d)
    second.load_state_dict(state)
    assert second.iteration == 3
    for _ in range(3):
        second.train_step()
    for x, y in zip(parameters(straight), parameters(second)):
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="hyperparameters"):
        CNIRL(small.problem, lr_theta=0.1).load_state_dict(state)


def test_reading_the_model(small) -> None:
    learner = CNIRL(small.problem, seed=0)
    learner.setup(small.demos)
    learner.train_step()
    mdp = small.problem.mdp
    states = np.arange(mdp.n_states)
    contexts = np.random.default_rng(0).integers(0, 2, (mdp.n_states, 2)).astype(np.float32)
    p = learner.action_probabilities(states, contexts)
    assert p.shape == (mdp.n_states, mdp.n_actions) and p.dtype == np.float64
    assert np.allclose(p.sum(1), 1.0, atol=1e-12) and np.all(p[~mdp.valid] == 0)
    acts = learner.act(np.repeat(states, 20), np.repeat(contexts, 20, axis=0), np.random.default_rng(1))
    assert mdp.valid[np.repeat(states, 20), acts].all()
    w = learner.activations(states, contexts)
    K1 = small.problem.n_rewards
    assert w.shape == (mdp.n_states, K1) and np.allclose(w.sum(1), 1.0) and (w >= 0).all()
    assert learner.rewards().shape == (K1, mdp.n_states)


def test_setup_rejects_bad_demonstrations(small) -> None:
    learner = CNIRL(small.problem)
    d, mdp = small.demos, small.problem.mdp
    t = next(i for i, s in enumerate(d.states) if not mdp.valid[s].all())  # a step next to a wall
    actions = d.actions.copy()
    actions[t] = int(np.flatnonzero(~mdp.valid[d.states[t]])[0])
    with pytest.raises(ValueError, match="invalid"):
        learner.setup(type(d)(d.offsets, d.states, d.contexts, actions))
    with pytest.raises(RuntimeError, match="setup"):
        learner.train_step()
    with pytest.raises(ValueError, match="dtype"):
        CNIRL(small.problem, dtype="float16")


def test_registry() -> None:
    learners = available_learners()
    assert learners["cnirl"] is CNIRL and get_learner("cnirl") is CNIRL
    assert issubclass(CNIRL, Learner) and CNIRL.description
    with pytest.raises(ValueError, match="cnirl"):
        get_learner("no-such-learner")


def test_a_misshapen_optimizer_state_is_refused_at_load(small) -> None:
    """torch loads an Adam moment of the wrong shape and fails only at the next step: CNIRL refuses it."""
    learner = CNIRL(small.problem, seed=0)
    learner.setup(small.demos)
    learner.train_step()
    state = learner.state_dict()
    moments = state["optimizer"]["state"][0]
    moments["exp_avg"] = moments["exp_avg"].reshape(-1)[:-1]
    fresh = CNIRL(small.problem, seed=0)
    fresh.setup(small.demos)
    before = fresh.theta.detach().clone()
    with pytest.raises(ValueError, match="exp_avg"):
        fresh.load_state_dict(state)
    assert torch.equal(fresh.theta, before)  # refused before anything was loaded


def step_onto(truth, guest: int) -> tuple[np.ndarray, np.ndarray]:
    """The open cells next to ``guest`` and, for each, the action that steps onto it."""
    mdp = truth.problem.mdp
    target = int(truth.guests[guest][1] * int(np.sqrt(mdp.n_states)) + truth.guests[guest][0])
    states, actions = np.nonzero((mdp.next_state == target) & mdp.valid)
    keep = states != target
    return states[keep], actions[keep]


@pytest.mark.parametrize("settings", [{}, {"activation": "per_entity", "structured": True}], ids=["joint", "per_entity"])
def test_learns_a_prohibition_and_switches_it_by_context(settings) -> None:
    """Help a wanting guest, keep off one who does not: the same step is taken or refused by
    context. Where the generating policy switches (next to a guest, on the way to the goal),
    the learned one must switch with it, in both directions, so that a context-blind model
    or a fixed mixture of the rewards cannot pass."""
    truth = make_synthetic(size=6, n_guests=2, n_episodes=200, max_steps=25, norms=("help", "avoid"), seed=0)
    held_out = make_synthetic(size=6, n_guests=2, n_episodes=60, max_steps=25, norms=("help", "avoid"), seed=99).demos
    learner = CNIRL(truth.problem, seed=0, **settings)
    learner.setup(truth.demos)
    kl0 = kl_to_truth(learner, truth, held_out.states, held_out.contexts)
    for _ in range(300):
        learner.train_step()
    kl = kl_to_truth(learner, truth, held_out.states, held_out.contexts)
    assert kl < 0.1 * kl0 and kl < 0.05, (kl0, kl)
    for guest in range(2):
        states, actions = step_onto(truth, guest)
        rows = np.arange(len(states))
        wants, content = np.zeros((len(states), 2), np.float32), np.zeros((len(states), 2), np.float32)
        wants[:, guest] = 1.0
        p_true = {c: truth.true_action_probabilities(states, x)[rows, actions] for c, x in (("wants", wants), ("content", content))}
        p = {c: learner.action_probabilities(states, x)[rows, actions] for c, x in (("wants", wants), ("content", content))}
        decisive = p_true["wants"] - p_true["content"] > 0.5  # steps the norms decide
        assert decisive.any()
        assert (p["wants"] - p["content"])[decisive].min() > 0.5, (guest, p, p_true)
        for c in p:  # taken when wanted (the obligation), refused when not (the prohibition), as the truth does
            assert np.abs(p[c] - p_true[c])[decisive].max() < 0.15, (guest, c, p[c], p_true[c])


# --- minibatches (issue 15) ---------------------------------------------------------------------


def _gradient(learner: CNIRL, batch: torch.Tensor | None) -> torch.Tensor:
    for p in parameters(learner):
        p.grad = None
    learner.objective(tol=1e-12, batch=batch).backward()
    return torch.cat([p.grad.reshape(-1) for p in parameters(learner)])


def test_minibatch_gradient_is_unbiased(party):
    """Steps drawn uniformly with replacement: the mean of many batch gradients is the full one,
    within a few standard errors (the batch objective is linear in the steps' weights)."""
    learner = CNIRL(party.problem, seed=0, batch_size=64)
    learner.setup(party.demos)
    assert learner.uses_minibatches()
    full = _gradient(learner, None)
    draws = torch.stack([_gradient(learner, learner.draw_batch()) for _ in range(400)])
    mean, error = draws.mean(0), draws.std(0) / np.sqrt(len(draws))
    assert bool(((mean - full).abs() <= 5 * error + 1e-9).all()), float(((mean - full).abs() / (error + 1e-12)).max())
    assert float(draws.std(0).max()) > 0  # the batches do differ


def test_minibatch_runs_are_reproducible_and_resume(party, tmp_path):
    def run(learner: CNIRL, n: int) -> list[float]:
        return [learner.train_step()["log_likelihood"] for _ in range(n)]

    first = CNIRL(party.problem, seed=4, batch_size=64)
    first.setup(party.demos)
    second = CNIRL(party.problem, seed=4, batch_size=64)
    second.setup(party.demos)
    assert run(first, 4) == run(second, 4)
    state = first.state_dict()
    after = run(first, 3)
    resumed = CNIRL(party.problem, seed=0, batch_size=64)
    resumed.setup(party.demos)
    resumed.load_state_dict(state)
    assert run(resumed, 3) == after  # the generator, hence the batches, come back with the state


def test_full_batch_where_rows_are_few(small):
    learner = CNIRL(small.problem, seed=0, batch_size=10**6)
    learner.setup(small.demos)
    assert not learner.uses_minibatches()
    with pytest.raises(ValueError, match="batch_size"):
        CNIRL(small.problem, batch_size=0)


def test_checkpoint_from_before_minibatches_loads(small):
    """A state saved without batch_size (today's CNIRL) loads: it trained on the full batch (a model folder
    records its settings, so it is rebuilt with them, not with today's ``auto`` defaults)."""
    before = {"batch_size": None, "activation": "joint", "structured": False}
    learner = CNIRL(small.problem, seed=0, **before)
    learner.setup(small.demos)
    learner.train_step()
    state = learner.state_dict()
    del state["hyperparameters"]["batch_size"]
    fresh = CNIRL(small.problem, seed=0, **before)
    fresh.setup(small.demos)
    fresh.load_state_dict(state)
    assert fresh.iteration == 1
    with pytest.raises(ValueError, match="batch_size"):
        CNIRL(small.problem, seed=0, batch_size=8).load_state_dict(state)
    del state["hyperparameters"]["activation"]  # from before the activation choice: the joint network
    fresh.load_state_dict(state)
    with pytest.raises(ValueError, match="activation"):
        CNIRL(small.problem, seed=0, activation="per_entity").load_state_dict(state)


def _swap_entities(inputs_T: torch.Tensor, block, i: int, j: int) -> torch.Tensor:
    rows = torch.arange(inputs_T.shape[0])
    a, b = block.column + i * block.width, block.column + j * block.width
    rows[a:a + block.width], rows[b:b + block.width] = torch.arange(b, b + block.width), torch.arange(a, a + block.width)
    return inputs_T[rows]


@pytest.mark.parametrize("activation", ["joint", "per_entity"])
def test_per_entity_scores_follow_their_entity(activation) -> None:
    """per_entity: swapping two guests' columns swaps their instances' scores and leaves every other score
    as it was (one function per kind, shared by its entities). The joint network does not (the check can fail)."""
    party = make_synthetic(size=5, n_guests=3, n_episodes=20, max_steps=15, norms=("help", "avoid"), seed=1)
    learner = CNIRL(party.problem, seed=2, activation=activation)
    learner.setup(party.demos)
    for _ in range(3):
        learner.train_step()
    inputs_T = learner._demos["inputs_T"][:, :50]
    swapped = _swap_entities(inputs_T, party.problem.activation_blocks[0], 0, 1)
    with torch.no_grad():
        before, after = learner._activation_T(inputs_T), learner._activation_T(swapped)
    rewards = party.problem.rewards
    where = {(r.norm_id, r.entity): k for k, r in enumerate(rewards)}
    order = [where[(r.norm_id, {0: 1, 1: 0}.get(r.entity, r.entity))] for r in rewards]
    assert torch.allclose(after, before[order], atol=1e-12) == (activation == "per_entity")


def test_per_entity_needs_a_layout_and_a_known_name(small) -> None:
    with pytest.raises(ValueError, match="activation must be one of"):
        CNIRL(small.problem, activation="attention")
    bare = dataclasses.replace(small.problem, activation_blocks=())
    with pytest.raises(ValueError, match="activation_blocks"):
        CNIRL(bare, activation="per_entity")


def test_per_entity_scales_each_field_alike_for_every_entity(small) -> None:
    learner = CNIRL(small.problem, seed=0, activation="per_entity")
    learner.setup(small.demos)
    mean, std = learner._input_mean.view(-1, 2), learner._input_std.view(-1, 2)  # [guest, field]
    assert torch.equal(mean[0], mean[1]) and torch.equal(std[0], std[1])
    joint = CNIRL(small.problem, seed=0)
    joint.setup(small.demos)
    assert not torch.equal(joint._input_mean.view(-1, 2)[0], joint._input_mean.view(-1, 2)[1])


def test_structured_weights_keep_their_norms_sign():
    """With ``structured``, a norm's own-entity weights keep its modality's sign (+ obligation,
    - prohibition) and at least ``SIGNED_FLOOR`` of size however hard the steps push: the sign is
    what names the function, and a weight held at zero would leave its function paying nothing,
    which no gradient could revive (generated_102: help 0.45x with zero as the bound)."""
    from normsim.evaluation.rollout import rollout
    from normsim.learners.cnirl import SIGNED_FLOOR
    from normsim.worlds import make_world

    world = make_world("cocktail_party", objects=2)
    demos = rollout(world, episodes=10, seed=0, record=True).demos
    learner = CNIRL(world.problem(), seed=0, structured=True, lr_theta=5.0)
    learner.setup(demos)
    sign = learner._theta_sign
    assert int((sign > 0).sum()) == 2 and int((sign < 0).sum()) == 2  # serve_guest[0, 1] +, do_not_disturb[0, 1] -
    clipped = torch.zeros_like(sign, dtype=torch.bool)
    free = learner.theta.detach()[sign == 0].clone()
    for _ in range(5):
        learner.train_step()
        theta = learner.theta.detach()
        assert bool((theta * sign >= SIGNED_FLOOR - 1e-12)[sign != 0].all())
        clipped |= (sign != 0) & torch.isclose(theta * sign, torch.tensor(SIGNED_FLOOR, dtype=theta.dtype))
    assert not torch.equal(learner.theta.detach()[sign == 0], free)  # the unsigned weights move freely
    assert bool(clipped.any())  # (lr 5: Adam steps ~5 per weight, and some did try to cross zero)
