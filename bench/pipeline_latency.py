"""Latency of one live decision: ``DecisionPipeline.decide`` (N = 1) per method, p50 / p99.

The inputs are those of a real episode: a ``World`` (static scenario) is flown by the method
in-process and, at each step, the pipeline gets what a vehicle would report (own state,
hostiles by ICAO, mission state); the time of ``decide`` (building the DecisionInput, slots,
``Method.decide``, the record) is measured. The issue's target for the whole pipeline is
p99 <= 0.5 ms; pso and gt plan by search and are far slower by design.

Torch runs on one thread (``--torch-threads``, as every ``icsrl`` command does by default).

Usage: ``python bench/pipeline_latency.py [--methods straight,pso,gt,ddqn,ics] [--steps 200]
[--json bench/results/pipeline_latency.json]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from _timing import lap, write_json

from icsrl_mav.methods import METHODS, make_method
from icsrl_mav.pipeline import DecisionPipeline, HostileMeasurement, MissionState, OwnState, PipelineConfig
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import World

ICAO_BASE = 0xC1C500


def reports(world: World, origin: np.ndarray, t_s: float) -> tuple[OwnState, list[HostileMeasurement], MissionState]:
    x = world.decision_input()
    p, v = x.pos_m[0] - origin, x.vel_m_s[0]
    own = OwnState(t_s, float(p[0]), float(p[1]), float(v[0]), float(v[1]), float(x.heading_rad[0]))
    hostiles = [
        HostileMeasurement(
            ICAO_BASE + int(k),
            t_s,
            *(float(c) for c in x.hostile_pos_m[0, k] - origin),
            *map(float, x.hostile_vel_m_s[0, k]),
        )
        for k in np.flatnonzero(x.hostile_valid[0])
    ]
    tgt = x.target_m[0] - origin
    return own, hostiles, MissionState(float(tgt[0]), float(tgt[1]), float(x.t_s[0]), float(x.attack_time_s[0]))


def measure(method: str, steps: int, seed: int) -> dict[str, float]:
    config = get_scenario("static")
    times: list[float] = []
    hostile_steps = 0
    episode = 0
    while len(times) < steps:
        world = World(config, n=1, seed=np.random.SeedSequence([seed, episode]))
        origin = world.pos[0].copy()
        pipeline = DecisionPipeline(
            PipelineConfig(config, (float(origin[0]), float(origin[1])), icao_base=ICAO_BASE),
            make_method(method, config, seed=seed + episode),
        )
        pipeline.start(0.0)
        step = 0
        while not world.done[0] and len(times) < steps:
            own, hostiles, mission = reports(world, origin, float(step))
            with lap(times):
                record = pipeline.decide(float(step), own, hostiles, mission)
            hostile_steps += bool(hostiles)
            world.step(record.decision.command)
            step += 1
        episode += 1
    ms = np.array(times[5:]) * 1e3  # the first calls warm caches (torch, numpy)
    return {
        "decisions": len(ms),
        "with_hostiles": hostile_steps,
        "p50_ms": round(float(np.percentile(ms, 50)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "max_ms": round(float(ms.max()), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--methods", default="straight,pso,gt,ddqn,ics")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.torch_threads)
    rows = {}
    for name in args.methods.split(","):
        if METHODS[name].unavailable() is not None:
            print(f"{name:9s} skipped: {METHODS[name].unavailable()}")
            continue
        rows[name] = measure(name, args.steps, args.seed)
        r = rows[name]
        print(
            f"{name:9s} p50 {r['p50_ms']:8.3f} ms  p99 {r['p99_ms']:8.3f} ms  max {r['max_ms']:8.3f} ms  "
            f"({r['decisions']} decisions, {r['with_hostiles']} with hostiles)"
        )
    write_json(args.json, {"methods": rows, "torch_threads": args.torch_threads})


if __name__ == "__main__":
    main()
