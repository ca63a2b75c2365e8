"""Seconds per CNIRL training iteration against the number of guests (the paper's Fig. 6 claim).

    python benchmarks/cnirl_iteration.py [--guests 1 2 5 10 20] [--iterations 50] [--warmup 20] [--threads 1]

A cocktail-party-sized synthetic problem per N (normsim.testing.make_synthetic): a 15 x 15 grid, 5
actions, phi = [at goal, at guest 1..N], K + 1 = 1 + 2N reward functions (domain, help and
avoid per guest), 200 demonstrations of at most 40 steps from (4, 0), activation input 2
per guest, gamma 0.95, beta 5. ``measure(problem, demos, iterations)`` takes any
LearningProblem and Demonstrations, so a real world can replace the synthetic one.

It also times a plain-loop implementation of the same iteration (``LoopCNIRL``: Python
loops over states, actions, reward functions and demonstration steps, as in the authors'
published code), started from the vectorised learner's state so that both do equal work:
the same fixed-point rule, tolerance and warm starts, hence the same number of sweeps
(checked, with the parameters after the step). It runs at 1 and 2 guests, and at 5 when
the smaller runs predict under ``--loop-budget`` seconds.

One torch thread by default (as the CLI): the tensors are ~10^4 elements, so intra-op
threads only add synchronisation, and stall whenever the machine is shared.
Writes benchmarks/results/cnirl_iteration.json (atomically) and prints a table.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]

from normsim.demos import Demonstrations
from normsim.files import write_atomic
from normsim.learners.cnirl import CNIRL
from normsim.testing import make_synthetic  # the generator shared with the tests
from normsim.core.problem import LearningProblem

OUTPUT = ROOT / "benchmarks" / "results" / "cnirl_iteration.json"


def party(n_guests: int, n_demos: int = 200, max_steps: int = 40, seed: int = 0):
    """The cocktail-party-sized synthetic problem with N guests."""
    return make_synthetic(size=15, n_guests=n_guests, n_episodes=n_demos, max_steps=max_steps,
                          norms=("help", "avoid"), start=(4, 0), goal=(14, 14), gamma=0.95, beta=5.0, seed=seed)


# --- the vectorised learner -------------------------------------------------------------------


def measure_stats(problem: LearningProblem, demos: Demonstrations, iterations: int = 50, *, warmup: int = 20,
                  seed: int = 0, **hyperparameters: Any) -> dict[str, Any]:
    """Per-iteration wall-clock statistics of ``CNIRL.train_step`` after ``warmup`` steps.

    The warm-up leaves out the first value iterations (from cold, then from parameters that
    still move fast), which a training run of hundreds of iterations amortises; every timed
    step warm-starts from the one before, as in training. The median is reported because
    a shared machine adds outliers; the mean and the warm-up's mean are kept too.
    """
    learner = CNIRL(problem, seed=seed, **hyperparameters)
    learner.setup(demos)
    start = time.perf_counter()
    for _ in range(warmup):
        learner.train_step()
    warmup_mean = (time.perf_counter() - start) / warmup if warmup else None
    times, sweeps, adjoint = [], [], []
    for _ in range(iterations):
        start = time.perf_counter()
        row = learner.train_step()
        times.append(time.perf_counter() - start)
        sweeps.append(row["vi_sweeps"])
        adjoint.append(row["adjoint_sweeps"])
    return {
        "median_s": statistics.median(times), "mean_s": statistics.fmean(times), "min_s": min(times),
        "warmup_mean_s": warmup_mean,
        "vi_sweeps": statistics.fmean(sweeps), "adjoint_sweeps": statistics.fmean(adjoint),
        "log_likelihood": row["log_likelihood"], "learner": learner,
    }


def measure(problem: LearningProblem, demos: Demonstrations, iterations: int = 50, **kwargs: Any) -> float:
    """Seconds per CNIRL training iteration (the median over ``iterations`` timed steps)."""
    return measure_stats(problem, demos, iterations, **kwargs)["median_s"]


# --- the same iteration in plain Python loops ------------------------------------------------------


class LoopCNIRL:
    """``CNIRL.train_step`` by plain loops, started from a set-up CNIRL's exact state.

    Soft value iteration per reward function by loops over states and actions, with the
    vectorised solver's fixed-point rule (one-step Anderson, the same test cadence, bound
    refresh and restart guard) so the sweep counts agree; the likelihood and its gradient
    per demonstration step by loops (network forward and backward included); the theta
    gradient by the adjoint fixed point by loops; Adam by loops.
    """

    def __init__(self, learner: CNIRL, demos: Demonstrations):
        from normsim.planning import _CHECK_EVERY, _GUARD_EVERY, _effective_tol, _low

        self.check_every, self.guard_every = _CHECK_EVERY, _GUARD_EVERY
        mdp = learner.problem.mdp
        self.S, self.A, self.K = mdp.n_states, mdp.n_actions, learner.n_rewards
        self.gamma, self.beta, self.l2 = learner.gamma, learner.beta, learner.l2
        self.tol = _effective_tol(learner.vi_tol, torch.float64)
        self.adjoint_tol = _effective_tol(learner.adjoint_tol, torch.float64)
        self.max_iter, self.low = learner.vi_max_iter, _low(torch.float64)
        self.next = mdp.next_state.tolist()
        self.actions_of = [[a for a in range(self.A) if mdp.valid[s, a]] for s in range(self.S)]
        self.log_n = [math.log(len(a)) for a in self.actions_of]
        self.phi = mdp.features.tolist()
        self.tanh = learner.hyperparameters["nonlinearity"] == "tanh"
        self.extrapolate = learner.extrapolate
        x = ((learner._features(demos.states, demos.contexts) - learner._input_mean) / learner._input_std).tolist()
        self.steps = list(zip(demos.states.tolist(), demos.actions.tolist(), x))
        self.params = [learner.theta.detach().tolist()] + [t.detach().tolist() for t in learner.alpha.parameters()]
        mask = getattr(learner, "_theta_mask", None)  # which features each reward function may use
        self.mask = torch.ones_like(learner.theta).tolist() if mask is None else mask.tolist()
        opt = learner._optimizer
        self.adam = []  # per parameter: [lr, beta1, beta2, eps, step, m, v]
        for group in opt.param_groups:
            for t in group["params"]:
                st = opt.state.get(t, {})
                m = st["exp_avg"].tolist() if st else _zeros_like(t.detach().tolist())
                v = st["exp_avg_sq"].tolist() if st else _zeros_like(t.detach().tolist())
                step = float(st["step"]) if st else 0.0
                self.adam.append([group["lr"], *group["betas"], group["eps"], step, m, v])
        rec = learner._record
        as_list = lambda t: None if t is None else t.tolist()  # noqa: E731
        self.V, self.V_prev = as_list(rec.V), as_list(learner._previous_V)
        self.y, self.y_prev = as_list(rec.adjoint), as_list(learner._previous_adjoint)
        self.sweeps = self.adjoint_sweeps = 0

    # fixed point, mirroring planning._fixed_point with memory = 1
    def _fixed_point(self, step, x0, tol, scale, joint=False):
        K = len(x0)
        x = x0
        g = step(x)
        it = 1
        f = [[g[k][s] - x[k][s] for s in range(len(g[k]))] for k in range(K)]
        best = [math.inf] * K
        hist = None
        def bound():
            mags = [max(abs(v) for v in g[k]) for k in range(K)]
            return [tol * (scale + (max(mags) if joint else mags[k])) for k in range(K)]

        limit = bound()
        while True:
            if it % self.check_every == 0 or it == 1 or it >= self.max_iter:
                res = [max(abs(v) for v in f[k]) for k in range(K)]
                if all(res[k] <= limit[k] for k in range(K)):
                    limit = bound()
                    if all(res[k] <= limit[k] for k in range(K)):
                        return g, it
                if it >= self.max_iter:
                    return g, it
                if it % self.guard_every == 0:
                    limit = bound()
                    if hist is not None:
                        for k in range(K):
                            if res[k] > 10.0 * best[k]:
                                hist[0][k] = [0.0] * len(f[k])
                                hist[1][k] = [0.0] * len(f[k])
                    best = [min(best[k], res[k]) for k in range(K)]
            if hist is None:
                x_new = g
            else:
                dF, dG = hist
                x_new = []
                for k in range(K):
                    num = sum(a * b for a, b in zip(dF[k], f[k]))
                    den = sum(a * a for a in dF[k]) + 2.2250738585072014e-308
                    c = num / den
                    x_new.append([gv - c * dv for gv, dv in zip(g[k], dG[k])])
            g_new = step(x_new)
            it += 1
            f_new = [[g_new[k][s] - x_new[k][s] for s in range(len(g_new[k]))] for k in range(K)]
            hist = ([[a - b for a, b in zip(f_new[k], f[k])] for k in range(K)],
                    [[a - b for a, b in zip(g_new[k], g[k])] for k in range(K)])
            x, g, f = x_new, g_new, f_new

    @staticmethod
    def _extrapolated(cur, prev):
        if cur is None or prev is None:
            return cur
        return [[2 * a - b for a, b in zip(ck, pk)] for ck, pk in zip(cur, prev)]

    def iteration(self) -> float:
        S, A, K, gamma, beta = self.S, self.A, self.K, self.gamma, self.beta
        theta = self.params[0]
        D = len(theta[0])
        mask = self.mask
        R = [[sum(theta[k][d] * mask[k][d] * self.phi[s][d] for d in range(D)) for s in range(S)] for k in range(K)]

        # forward: U = beta V, per reward function, per state, per valid action
        def sweep(U):
            out = []
            for k in range(K):
                row = []
                for s in range(S):
                    base = beta * R[k][s] - self.log_n[s]
                    xs = [base + gamma * U[k][self.next[s][a]] for a in self.actions_of[s]]
                    m = max(xs)
                    row.append(m + math.log(sum(math.exp(max(v - m, self.low)) for v in xs)))
                out.append(row)
            return out

        init = self._extrapolated(self.V, self.V_prev) if self.extrapolate else self.V
        U0 = [[0.0] * S for _ in range(K)] if init is None else [[beta * v for v in row] for row in init]
        U, self.sweeps = self._fixed_point(sweep, U0, self.tol, beta)
        V = [[u / beta for u in row] for row in U]
        self.V_prev, self.V = self.V, V
        Q = [[[R[k][s] + gamma * V[k][self.next[s][a]] for a in range(A)] for s in range(S)] for k in range(K)]

        # likelihood and its gradient, step by step
        layers = [(self.params[i], self.params[i + 1]) for i in range(1, len(self.params), 2)]
        grads_net = [(_zeros_like(W), [0.0] * len(b)) for W, b in layers]
        G = [[[0.0] * A for _ in range(S)] for _ in range(K)]  # d loglik / dQ
        T = len(self.steps)
        loglik = 0.0
        for s, a_t, x in self.steps:
            hs = [x]
            h = x
            for i, (W, b) in enumerate(layers):
                z = [sum(wij * hj for wij, hj in zip(Wi, h)) + bi for Wi, bi in zip(W, b)]
                h = z if i == len(layers) - 1 else ([math.tanh(v) for v in z] if self.tanh else [max(v, 0.0) for v in z])
                hs.append(h)
            mz = max(h)
            e = [math.exp(v - mz) for v in h]
            tot = sum(e)
            act = [v / tot for v in e]
            valid = self.actions_of[s]
            qbar = {a: sum(act[k] * Q[k][s][a] for k in range(K)) for a in valid}
            m = max(beta * q for q in qbar.values())
            lse = m + math.log(sum(math.exp(beta * q - m) for q in qbar.values()))
            loglik += (beta * qbar[a_t] - lse) / T
            dq = {a: beta * ((1.0 if a == a_t else 0.0) - math.exp(beta * qbar[a] - lse)) / T for a in valid}
            dact = [0.0] * K
            for k in range(K):
                for a in valid:
                    G[k][s][a] += act[k] * dq[a]
                    dact[k] += Q[k][s][a] * dq[a]
            mean = sum(ak * dk for ak, dk in zip(act, dact))
            dz = [ak * (dk - mean) for ak, dk in zip(act, dact)]
            for i in range(len(layers) - 1, -1, -1):
                W, _ = layers[i]
                gW, gb = grads_net[i]
                h_in = hs[i]
                for r, dzr in enumerate(dz):
                    gb[r] += dzr
                    row = gW[r]
                    for c, hc in enumerate(h_in):
                        row[c] += dzr * hc
                if i:
                    dh = [sum(W[r][c] * dz[r] for r in range(len(dz))) for c in range(len(h_in))]
                    dz = [d * (1.0 - hc * hc) for d, hc in zip(dh, h_in)] if self.tanh else [d * (hc > 0) for d, hc in zip(dh, h_in)]

        # theta gradient: the adjoint fixed point y = P^T (G + gamma pi y), loss = -loglik
        Gl = [[[-v for v in Q_sa] for Q_sa in Gk] for Gk in G]
        gpi = []
        for k in range(K):
            rows = []
            for s in range(S):
                valid = self.actions_of[s]
                m = max(beta * Q[k][s][a] for a in valid)
                e = {a: math.exp(beta * Q[k][s][a] - m) for a in valid}
                tot = sum(e.values())
                rows.append({a: gamma * e[a] / tot for a in valid})
            gpi.append(rows)
        b = [[0.0] * S for _ in range(K)]
        for k in range(K):
            for s in range(S):
                for a in range(A):
                    b[k][self.next[s][a]] += Gl[k][s][a]
        # as planning does: solve each state's sure self-loops exactly (Jacobi splitting)
        inv = [[1.0 / (1.0 - sum(w for a, w in gpi[k][s].items() if self.next[s][a] == s)) for s in range(S)] for k in range(K)]
        b = [[b[k][s] * inv[k][s] for s in range(S)] for k in range(K)]

        def adjoint_sweep(y):
            inflow = [[0.0] * S for _ in range(K)]
            for k in range(K):
                for s in range(S):
                    for a, w in gpi[k][s].items():
                        t = self.next[s][a]
                        if t != s:
                            inflow[k][t] += w * y[k][s]
            return [[b[k][s] + inv[k][s] * inflow[k][s] for s in range(S)] for k in range(K)]

        y_init = self._extrapolated(self.y, self.y_prev) if self.extrapolate else self.y
        y, self.adjoint_sweeps = self._fixed_point(adjoint_sweep, [list(r) for r in b] if y_init is None else y_init,
                                                   self.adjoint_tol, 0.0, joint=True)
        self.y_prev, self.y = self.y, y
        dR = [[sum(Gl[k][s]) + gamma * y[k][s] for s in range(S)] for k in range(K)]
        g_theta = [[mask[k][d] * sum(dR[k][s] * self.phi[s][d] for s in range(S)) for d in range(D)] for k in range(K)]

        # loss gradients (loss = l2 * sum W^2 - loglik) and Adam, by loops
        grads = [g_theta]
        for (W, _), (gW, gb) in zip(layers, grads_net):
            grads.append([[-g + 2 * self.l2 * w for g, w in zip(gr, wr)] for gr, wr in zip(gW, W)])
            grads.append([-g for g in gb])
        for p, g, st in zip(self.params, grads, self.adam):
            _adam(p, g, st)
        return loglik


def _zeros_like(x):
    return [_zeros_like(v) for v in x] if isinstance(x, list) else 0.0


def _adam(p: list, g: list, st: list) -> None:
    """torch.optim.Adam's update (no weight decay, no amsgrad) on nested lists, in place."""
    lr, b1, b2, eps, step, m, v = st
    step += 1
    st[4] = step
    c1, c2 = 1 - b1**step, math.sqrt(1 - b2**step)

    def rec(p, g, m, v):
        for i in range(len(p)):
            if isinstance(p[i], list):
                rec(p[i], g[i], m[i], v[i])
            else:
                m[i] = b1 * m[i] + (1 - b1) * g[i]
                v[i] = b2 * v[i] + (1 - b2) * g[i] * g[i]
                p[i] -= lr / c1 * m[i] / (math.sqrt(v[i]) / c2 + eps)

    rec(p, g, m, v)


def measure_loop(problem: LearningProblem, demos: Demonstrations, iterations: int = 1, *, warmup: int = 20,
                 seed: int = 0, **hyperparameters: Any) -> dict[str, Any]:
    """Seconds per plain-loop iteration, from the vectorised learner's state after ``warmup``
    steps; also how far the loop's parameters and sweep counts are from the vectorised step's."""
    learner = CNIRL(problem, seed=seed, **hyperparameters)
    learner.setup(demos)
    for _ in range(warmup):
        learner.train_step()
    loop = LoopCNIRL(learner, demos)
    times, agree = [], []
    for _ in range(iterations):
        start = time.perf_counter()
        loop.iteration()
        times.append(time.perf_counter() - start)
        row = learner.train_step()
        vec = [learner.theta.detach()] + [t.detach() for t in learner.alpha.parameters()]
        agree.append({
            "max_param_diff": max(float((torch.tensor(p, dtype=torch.float64) - v).abs().max()) for p, v in zip(loop.params, vec)),
            "sweeps": [loop.sweeps, int(row["vi_sweeps"])], "adjoint_sweeps": [loop.adjoint_sweeps, int(row["adjoint_sweeps"])],
        })
    return {"mean_s": statistics.fmean(times), "min_s": min(times), "agreement": agree}


# --- the run -----------------------------------------------------------------------------------------


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads()}


def _load() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--guests", type=int, nargs="+", default=[1, 2, 5, 10, 20])
    parser.add_argument("--iterations", type=int, default=50, help="timed iterations per N (after the warm-up)")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--demos", type=int, default=200)
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (0: leave torch's default)")
    parser.add_argument("--loop-guests", type=int, nargs="*", default=[1, 2, 5])
    parser.add_argument("--loop-iterations", type=int, default=1)
    parser.add_argument("--loop-budget", type=float, default=60.0, help="skip a loop run predicted to take longer (s)")
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    load_before = _load()

    rows: dict[int, dict[str, Any]] = {}
    problems = {}
    for n in sorted(set(args.guests) | set(args.loop_guests)):
        truth = party(n, args.demos, args.max_steps)
        problems[n] = truth
    for n in sorted(args.guests):
        truth = problems[n]
        stats = measure_stats(truth.problem, truth.demos, args.iterations, warmup=args.warmup)
        learner = stats.pop("learner")
        rows[n] = {"guests": n, "reward_functions": truth.problem.n_rewards, "steps": truth.demos.n_steps,
                   "distinct_state_contexts": int(learner._demos["states"].numel()), **stats}
        print(f"  N={n:>2}: {1e3 * stats['median_s']:7.2f} ms/iteration", flush=True)

    loops: dict[int, dict[str, Any]] = {}
    per_reward: list[tuple[int, float]] = []
    for n in sorted(args.loop_guests):
        truth = problems[n]
        if len(per_reward) >= 2:  # predict from the smaller runs: linear in the reward functions
            (k1, t1), (k2, t2) = per_reward[-2:]
            predicted = t2 + (t2 - t1) / (k2 - k1) * (truth.problem.n_rewards - k2)
            if predicted * args.loop_iterations > args.loop_budget:
                print(f"  loop N={n}: skipped (predicted {predicted:.0f} s per iteration)")
                loops[n] = {"skipped": True, "predicted_s": predicted}
                continue
        result = measure_loop(truth.problem, truth.demos, args.loop_iterations, warmup=args.warmup)
        loops[n] = result
        per_reward.append((truth.problem.n_rewards, result["mean_s"]))
        print(f"  loop N={n:>2}: {result['mean_s']:7.2f} s/iteration  (agreement {result['agreement'][0]})", flush=True)

    t5, t20 = rows.get(5, {}).get("median_s"), rows.get(20, {}).get("median_s")
    summary: dict[str, Any] = {
        "ratio_t20_t5": t20 / t5 if t5 and t20 else None,
        "target_ratio_le_5": (t20 / t5 <= 5) if t5 and t20 else None,
        "target_t5_le_10ms": (t5 <= 0.010) if t5 else None,
        "speedup_over_loops": {n: loops[n]["mean_s"] / rows[n]["median_s"]
                               for n in loops if n in rows and not loops[n].get("skipped")},
    }
    result = {
        "benchmark": "cnirl_iteration",
        "command": "python benchmarks/cnirl_iteration.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {**_machine(), "load_average_before": load_before, "load_average_after": _load()},
        "config": {"grid": "15x15", "actions": 5, "demonstrations": args.demos, "max_steps": args.max_steps,
                   "gamma": 0.95, "beta": 5.0, "iterations": args.iterations, "warmup": args.warmup,
                   "hyperparameters": "CNIRL defaults"},
        "vectorised": [rows[n] for n in sorted(rows)],
        "loops": {str(n): loops[n] for n in sorted(loops)},
        "summary": {k: ({str(n): v for n, v in val.items()} if isinstance(val, dict) else val) for k, val in summary.items()},
    }
    write_atomic(args.output, json.dumps(result, indent=2, default=float) + "\n")

    print(f"\nCNIRL seconds per iteration ({_machine()['cpu']}, {torch.get_num_threads()} torch thread(s), "
          f"load {load_before})")
    print(f"{'guests':>6} {'K+1':>4} {'steps':>6} {'pairs':>6} {'median ms':>10} {'min ms':>8} {'sweeps':>7} {'adjoint':>8} {'loops s':>8} {'speed-up':>9}")
    for n in sorted(rows):
        r = rows[n]
        loop = loops.get(n, {})
        loop_s = f"{loop['mean_s']:8.2f}" if loop and not loop.get("skipped") else f"{'-':>8}"
        speed = f"{summary['speedup_over_loops'][n]:8.0f}x" if n in summary["speedup_over_loops"] else f"{'-':>9}"
        print(f"{n:>6} {r['reward_functions']:>4} {r['steps']:>6} {r['distinct_state_contexts']:>6} {1e3 * r['median_s']:>10.2f} "
              f"{1e3 * r['min_s']:>8.2f} {r['vi_sweeps']:>7.1f} {r['adjoint_sweeps']:>8.1f} {loop_s} {speed}")
    if summary["ratio_t20_t5"] is not None:
        print(f"t(20) / t(5) = {summary['ratio_t20_t5']:.2f} (target <= 5); t(5) = {1e3 * t5:.2f} ms (target <= 10 ms)")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
