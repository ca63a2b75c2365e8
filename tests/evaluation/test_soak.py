"""Soak: many rollout episodes in one process keep memory flat and throughput steady.

The slow test runs 10,000 episodes of the cocktail party (2 guests, the norm expert, scripted
guests) in blocks of 1000, and the default test 500 in blocks of 100, each block a ``rollout``
call of its own (a fresh env and expert each time, the world and its solved Q shared, as the
commands do). After a warm-up block the resident set size (``VmRSS`` of ``/proc/self/status``)
may grow by less than 10% (slow) or 25% (default). Throughput is measured in episodes per CPU
second (not wall time: this process shares its cores, and a busy neighbour must not fail the
test); the median of the last three blocks must reach 60% (default: 40%) of the first three's
-- a leak that slows every episode would pull it down -- and no block may fall below a quarter
of the fastest (CPU time still jitters by 2x on a loaded machine). Each block's rates
(per CPU second and per wall second) and RSS are printed (``pytest -s``).
"""
from __future__ import annotations

import gc
import resource
import statistics
import time
from pathlib import Path

import pytest

from normsim.evaluation.rollout import rollout
from normsim.worlds import make_world


def rss_mib() -> float:
    """The current resident set size (the peak from getrusage where /proc is missing)."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def soak(episodes: int, block: int, objects: int = 2) -> list[dict[str, float]]:
    world = make_world("cocktail_party", objects=objects)
    rollout(world, episodes=block, seed=10_000)  # warm-up: the expert's Q, CEL programs, allocator pools
    gc.collect()
    nan = float("nan")
    blocks = [{"block": -1, "episodes_per_s": nan, "episodes_per_wall_s": nan, "rss_mib": rss_mib(), "mean_length": nan}]
    for b in range(episodes // block):
        wall, cpu = time.perf_counter(), time.process_time()
        result = rollout(world, episodes=block, seed=b)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        assert result.metrics["help_rate"] >= 0.8  # the episodes are real ones
        gc.collect()
        blocks.append({"block": b, "episodes_per_s": block / cpu, "episodes_per_wall_s": block / wall, "rss_mib": rss_mib(),
                       "mean_length": float(result.lengths.mean())})
    for row in blocks:
        print(f"soak block {row['block']:>3}: {row['episodes_per_s']:7.1f} episodes/CPU-s {row['episodes_per_wall_s']:7.1f} "
              f"episodes/wall-s  RSS {row['rss_mib']:7.1f} MiB  mean length {row['mean_length']:.1f}")
    return blocks


def check(blocks: list[dict[str, float]], growth: float, trend: float) -> None:
    base = blocks[0]["rss_mib"]
    worst = max(row["rss_mib"] for row in blocks[1:])
    assert worst <= base * (1 + growth), f"RSS grew from {base:.1f} to {worst:.1f} MiB"
    rates = [row["episodes_per_s"] for row in blocks[1:]]
    shown = ", ".join(f"{r:.0f}" for r in rates)
    assert statistics.median(rates[-3:]) >= trend * statistics.median(rates[:3]), f"throughput fell: {shown} episodes/CPU-s"
    assert min(rates) >= 0.25 * max(rates), f"throughput unsteady: {shown} episodes/CPU-s"


def test_soak_short():
    check(soak(episodes=500, block=100), growth=0.25, trend=0.4)


@pytest.mark.slow
def test_soak_10000_episodes():
    check(soak(episodes=10_000, block=1000), growth=0.10, trend=0.6)
