"""Training throughput: env steps/s and gradient updates/s while training, beside a bare update loop.

For each method (``ddqn``: ``train_dqn``; ``ca``, ``ics``: ``train_ensemble``) a short run of the
``fast`` preset (evaluation off) is timed; then the same number of updates of the same network(s)
on random data of the same shapes, in the same process, after an untimed warm-up of each path
(one-time imports and loads are not steady-state training). The ratio ``training updates/s / bare
updates/s`` is the share of time spent learning (the issue's target: >= 0.8, i.e. collection, S_aug
and the replay cost <= 20%).

    .venv/bin/python bench/train_throughput.py [--env-steps 64000] [--methods ddqn,ca,ics] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from icsrl_mav.agents import get_preset
from icsrl_mav.agents.dqn import td_loss, train_dqn
from icsrl_mav.agents.ensemble_train import train_ensemble
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.replay import ReplayBatch
from icsrl_mav.observation import ObservationLayout
from icsrl_mav.scenario import get_scenario


def bare_updates(config, obs_sizes: list[int], updates: int) -> float:
    """Seconds for ``updates`` rounds of one double-DQN update per network on random batches."""
    nets = [
        (DuelingQNetwork(s, 15, config.hidden_sizes), DuelingQNetwork(s, 15, config.hidden_sizes)) for s in obs_sizes
    ]
    opts = [torch.optim.Adam(o.parameters(), lr=config.lr, foreach=True) for o, _ in nets]
    b = config.batch_size
    start = time.perf_counter()
    for _ in range(updates):
        for (online, target), opt, size in zip(nets, opts, obs_sizes, strict=True):
            batch = ReplayBatch(
                obs=torch.randn(b, size),
                actions=torch.randint(0, 15, (b,)),
                rewards=torch.randn(b),
                next_obs=torch.randn(b, size),
                dones=torch.zeros(b),
            )
            loss, _ = td_loss(online, target, batch, config)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(online.parameters(), config.max_grad_norm)
            opt.step()
    return time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env-steps", type=int, default=64_000)
    p.add_argument("--methods", default="ddqn,ca,ics")
    p.add_argument("--scenario", default="contested")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    # Learning from the first full batch on, so that the timed run is (almost) all steady-state
    # training: collection + S_aug + replay + updates, against the updates alone.
    config = get_preset("fast").replace(
        total_env_steps=args.env_steps, learning_starts=1_024, eval_episodes=0, eval_interval=10**9
    )
    scenario = get_scenario(args.scenario)
    plain = ObservationLayout.for_scenario(scenario).size
    aug = ObservationLayout.for_scenario(scenario, intent_leads=(5, 10)).size
    # Warm-up, untimed: the first run of a trainer in a process pays one-time costs (torch's lazy
    # imports on the first optimiser step, ~3 s here; the intent model's load) that a 30-minute
    # training run pays once and that would otherwise all fall on whichever row is timed first.
    warm = config.replace(total_env_steps=2 * config.learning_starts)
    train_dqn(warm, scenario)
    train_ensemble(warm, scenario, intent=True, scheme="shared")
    bare_updates(config, [plain, aug], 8)
    rows = []
    for method in args.methods.split(","):
        start = time.perf_counter()
        if method == "ddqn":
            updates = train_dqn(config, scenario).record.updates
            sizes = [plain]
        else:
            updates = train_ensemble(config, scenario, intent=method == "ics", scheme="shared").metrics["updates"]
            sizes = [plain, aug, plain] if method == "ics" else [plain] * 3
        wall = time.perf_counter() - start
        bare = bare_updates(config, sizes, updates)
        row = {
            "method": method,
            "scenario": scenario.name,
            "env_steps": args.env_steps,
            "wall_s": round(wall, 2),
            "env_steps_per_s": round(args.env_steps / wall, 1),
            "updates_per_s_training": round(updates / wall, 1),
            "updates_per_s_bare": round(updates / bare, 1),
            "learning_share": round(bare / wall, 3),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"torch_threads": torch.get_num_threads(), "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
