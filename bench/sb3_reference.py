"""An outside reference for our DQN trainer: Stable-Baselines3's DQN on the same env and step budget.

Both learners get the same number of environment steps on the registered gymnasium id
``icsrl/Infiltration-{scenario}-v0``. SB3: one ``gymnasium.make`` env, its default DQN settings
apart from the network, set to ours (256-256; SB3 has no dueling head). Ours: ``icsrl train
--method ddqn`` (``train_dqn``, the ``fast`` preset, 16 worlds per vector step), its epsilon
decaying over the first half of the budget, ``keep_best`` off so both ship their last network.
Each trained policy then plays the same greedy evaluation episodes (``icsrl evaluate``'s seed
and batches); the table gives SR, AEC, training env-steps/s and wall time, measured in this one
run on this machine.

    .venv/bin/python bench/sb3_reference.py [--steps 300000] [--scenario static] [--episodes 1000]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import icsrl_mav.env  # noqa: F401 - registers the gymnasium ids
from icsrl_mav.agents import get_preset
from icsrl_mav.agents.dqn import train_dqn
from icsrl_mav.agents.policy import DQNPolicy
from icsrl_mav.env import clip_observation
from icsrl_mav.evaluate import run_episodes
from icsrl_mav.observation import Decision, ObservationLayout, action_grid
from icsrl_mav.scenario import get_scenario
from icsrl_mav.world import RewardWeights


class SB3Policy:
    """A ``Method`` around an SB3 model: the env's encoding and clipping, then ``model.predict``."""

    def __init__(self, model, scenario) -> None:
        self.model, self.layout, self.grid = model, ObservationLayout.for_scenario(scenario), action_grid(scenario)

    def reset(self, mask) -> None:
        """Stateless."""

    def decide(self, x) -> Decision:
        obs = clip_observation(self.layout.encode(x)).astype(np.float32)
        action, _ = self.model.predict(obs, deterministic=True)
        action = np.asarray(action, dtype=np.int64)
        return Decision(command=self.grid[action], action=action)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300_000, help="environment steps for each learner")
    p.add_argument("--scenario", default="static")
    p.add_argument("--episodes", type=int, default=1000, help="greedy evaluation episodes per learner")
    p.add_argument("--eval-seed", type=int, default=0, help="evaluation seed (icsrl evaluate's default)")
    p.add_argument("--seed", type=int, default=0, help="training seed of both learners")
    p.add_argument("--json", default="bench/results/sb3_reference.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    scenario = get_scenario(args.scenario)
    rows = []

    # Ours.
    # The fast preset, its epsilon decay fitted to the budget (half of it, as in the seed-band runs).
    config = get_preset("fast").replace(
        total_env_steps=args.steps,
        epsilon_decay_steps=max(1, args.steps // 2),
        seed=args.seed,
        keep_best=False,
        eval_episodes=0,
    )
    t0 = time.perf_counter()
    ours = train_dqn(config, scenario, RewardWeights())
    ours_wall = time.perf_counter() - t0
    rows.append(("icsrl train_dqn (Dueling Double DQN, fast preset)", DQNPolicy(ours.network, scenario), ours_wall))

    # Stable-Baselines3.
    from stable_baselines3 import DQN

    env = gym.make(f"icsrl/Infiltration-{args.scenario}-v0")
    model = DQN("MlpPolicy", env, seed=args.seed, policy_kwargs={"net_arch": [256, 256]}, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    sb3_wall = time.perf_counter() - t0
    import stable_baselines3

    rows.append(
        (f"Stable-Baselines3 {stable_baselines3.__version__} DQN (defaults)", SB3Policy(model, scenario), sb3_wall)
    )

    results = []
    for name, policy, wall in rows:
        summary = run_episodes(lambda c, s, policy=policy: policy, scenario, args.episodes, args.eval_seed).summary()
        results.append(
            {
                "learner": name,
                "env_steps": args.steps,
                "train_wall_s": round(wall, 1),
                "env_steps_per_s": round(args.steps / wall, 1),
                "sr": summary["success_rate"],
                "sr_ci95": summary["success_rate_ci95"],
                "aec": summary["aec"],
            }
        )

    print(
        f"{args.scenario}, {args.steps:,} env steps each, seed {args.seed}; {args.episodes} greedy episodes, seed "
        f"{args.eval_seed}"
    )
    print(f"{'learner':<58} {'SR':>7} {'95% CI':>13} {'AEC':>5} {'steps/s':>8} {'wall s':>7}")
    for r in results:
        lo, hi = r["sr_ci95"]
        print(
            f"{r['learner']:<58} {100 * r['sr']:6.1f}% {100 * lo:5.1f}-{100 * hi:4.1f}% {r['aec']:5.2f} "
            f"{r['env_steps_per_s']:8.0f} {r['train_wall_s']:7.0f}"
        )
    out = {
        "scenario": args.scenario,
        "seed": args.seed,
        "eval_seed": args.eval_seed,
        "episodes": args.episodes,
        "python": platform.python_version(),
        "torch_threads": 1,
        "results": results,
        "speedup_env_steps_per_s": round(results[0]["env_steps_per_s"] / results[1]["env_steps_per_s"], 2),
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    print(f"ours / SB3 env-steps/s: {out['speedup_env_steps_per_s']}x; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
