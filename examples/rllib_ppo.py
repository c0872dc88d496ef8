"""Train our PettingZoo warehouse with RLlib's PPO: one policy shared by every robot, on a local Ray.

    python -m examples.rllib_ppo --robots 4 --layout classic --seconds 120

Every agent id ("robot_0", ...) maps to the one RLModule "shared" (parameter sharing, as our
`--arch shared`). Each iteration prints env steps, agent steps/s, the mean episode return (summed
over the robots, RLlib's measure) and deliveries per episode (read from the "episode" statistics
our env puts in the last step's infos), both over the last 100 episodes. At the end the trained
module plays `--eval-episodes` episodes through `agents.experiments.evaluate`, greedily (argmax) and sampled, on the
same seeds as `python -m agents.experiments.evaluate --policy ippo` (with and without `--deterministic`), so the two
trainers are compared alike.

PPO's settings are ours (`agents.learners.trainer.TrainConfig`): 128 x 128 tanh actor and critic, lr 2.5e-3,
gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, critic weight 0.5, gradient clip 0.5, 4 epochs of
8 minibatches over 6,400 env steps (our 64 warehouses x 100 steps); RLlib's KL penalty is off.
Needs `pip install -r requirements-research.txt`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from warehouse.settings import SEED_RANGE, int_in

MODULE = "shared"  # the one RLModule every robot maps to
ENV_NAME = "warehouse"


def make_env(env_config):
    """RLlib's env creator: our PettingZoo ParallelEnv behind RLlib's own wrapper."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from warehouse import parallel_env

    return ParallelPettingZooEnv(parallel_env(n_robots=env_config["n_robots"], layout=env_config["layout"],
                                              max_steps=env_config["max_steps"]))


def policy_mapping_fn(agent_id, episode=None, **kwargs):
    """Every robot plays the one shared module."""
    return MODULE


def log_deliveries(*, episode, metrics_logger, **kwargs):
    """RLlib callback on episode end: deliveries of the episode, from the final infos' "episode" statistics."""
    info = next(iter(episode.get_infos(-1).values()))
    metrics_logger.log_value("deliveries", info["episode"]["deliveries"], window=100)


def build_config(args):
    """The PPOConfig: our env, one module for all robots, our PPO settings."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"n_robots": args.robots, "layout": args.layout, "max_steps": 100})
        .multi_agent(policies={MODULE}, policy_mapping_fn=policy_mapping_fn)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[128, 128], fcnet_activation="tanh",
                                                   vf_share_layers=False))
        .env_runners(num_env_runners=args.env_runners, num_envs_per_env_runner=args.envs_per_runner)
        .learners(num_learners=0)  # the update runs in this process
        .training(train_batch_size_per_learner=args.batch, minibatch_size=args.batch * args.robots // 8,
                  num_epochs=4, lr=2.5e-3, gamma=0.99, lambda_=0.95, clip_param=0.2, entropy_coeff=0.01,
                  vf_loss_coeff=0.5, grad_clip=0.5, use_kl_loss=False)
        .callbacks(on_episode_end=log_deliveries)
        .debugging(seed=args.seed)
    )


class SharedModulePolicy:
    """The trained RLModule behind our Policy interface (act(engine) -> (E, N) actions): argmax, or sampled."""

    name = "rllib-ppo"

    def __init__(self, module, sample: bool = False, seed: int = 0):
        import torch

        self.module, self.sample = module, sample
        self.generator = torch.Generator().manual_seed(seed)

    def act(self, engine) -> np.ndarray:
        import torch

        obs = engine.observe()  # (E, N, D)
        with torch.no_grad():
            logits = self.module.forward_inference({"obs": torch.from_numpy(obs.reshape(-1, obs.shape[-1]))})[
                "action_dist_inputs"]
        if self.sample:
            actions = torch.multinomial(logits.softmax(-1), 1, generator=self.generator)[:, 0]
        else:
            actions = logits.argmax(-1)
        return actions.numpy().reshape(obs.shape[:2])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m examples.rllib_ppo", description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int_in(1, 16), default=4, help="robots in the warehouse (default 4)")
    p.add_argument("--layout", default="classic", help="map (default classic)")
    p.add_argument("--iterations", type=int_in(1, 100_000), default=None,
                   help="training iterations at most (default 10, or no cap with --seconds)")
    p.add_argument("--seconds", type=int_in(1, 86_400), default=None,
                   help="wall-clock budget: no iteration starts after this many seconds of training")
    p.add_argument("--env-runners", type=int_in(0, 64), default=1,
                   help="Ray actors sampling the env; 0 samples in this process (default 1)")
    p.add_argument("--envs-per-runner", type=int_in(1, 256), default=16,
                   help="warehouses each env runner steps together (default 16: 2.7x the samples/s of 1 here)")
    p.add_argument("--batch", type=int_in(100, 1_000_000), default=6400, help="env steps per update (default 6400)")
    p.add_argument("--eval-episodes", type=int_in(0, 10_000), default=100,
                   help="episodes the trained module plays at the end, greedy and sampled; 0: none (default 100)")
    p.add_argument("--seed", type=int_in(*SEED_RANGE), default=0)
    p.add_argument("--address", default=None, help="a Ray cluster to join (default: RAY_ADDRESS, else this machine)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end, no per-iteration lines")
    return p


def main(argv=None) -> int:
    """Train, print, evaluate; 0 on success, 2 (argparse's message naming the flag) on a bad flag."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from agents.evaluate import evaluate
    from agents.experiments.evaluate import check_world

    check_world(parser, args.layout, [args.robots])  # exit 2 naming --layout or --robots

    import ray
    import torch
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        EPISODE_RETURN_MEAN,
        LEARNER_RESULTS,
        NUM_AGENT_STEPS_SAMPLED_LIFETIME,
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
        NUM_MODULE_STEPS_SAMPLED_LIFETIME,
    )
    from ray.tune.registry import register_env

    from agents.experiments.sweep import connect
    from warehouse import WorldConfig

    torch.set_num_threads(1)  # the learner runs here
    start = time.perf_counter()
    ours = connect(args.address)  # the sweeps' Ray: this machine's (usage reports off), or the cluster given
    try:
        register_env(ENV_NAME, make_env)
        algo = build_config(args).build_algo()
        startup_s = time.perf_counter() - start
        history, began = [], time.perf_counter()
        iterations = args.iterations or (10 if args.seconds is None else 100_000)
        for i in range(iterations):
            result = algo.train()
            runners = result[ENV_RUNNER_RESULTS]
            elapsed = time.perf_counter() - began
            per_agent = runners[NUM_AGENT_STEPS_SAMPLED_LIFETIME]  # {"robot_0": steps, ...}
            row = {"iteration": i + 1, "seconds": round(elapsed, 1),
                   "env_steps": int(runners[NUM_ENV_STEPS_SAMPLED_LIFETIME]),
                   "agent_steps": int(sum(per_agent.values())),
                   "episode_return_mean": float(runners.get(EPISODE_RETURN_MEAN, float("nan"))),
                   "deliveries_mean": float(runners.get("deliveries", float("nan")))}
            row["agent_steps_per_s"] = round(row["agent_steps"] / elapsed)
            history.append(row)
            if not args.json:
                print(f"iter {row['iteration']:3d}  {row['seconds']:6.1f} s  env steps {row['env_steps']:8,}  "
                      f"agent steps/s {row['agent_steps_per_s']:6,}  return {row['episode_return_mean']:7.2f}  "
                      f"deliveries/episode {row['deliveries_mean']:5.2f}", flush=True)
            if args.seconds is not None and elapsed >= args.seconds:
                break
        summary = {"startup_s": round(startup_s, 1), **history[-1], "agents": sorted(per_agent),
                   # who played and who learned: the steps each module sampled, the modules updated
                   "module_steps": {m: int(n) for m, n in runners[NUM_MODULE_STEPS_SAMPLED_LIFETIME].items()},
                   "modules_trained": sorted(set(result[LEARNER_RESULTS]) - {"__all_modules__"})}
        if args.eval_episodes:  # the same episodes as agents.experiments.evaluate --seed (with --deterministic for greedy)
            world = WorldConfig(n_robots=args.robots, layout=args.layout, max_steps=100)
            for mode in ("greedy", "sampled"):
                policy = SharedModulePolicy(algo.get_module(MODULE), sample=mode == "sampled", seed=args.seed)
                scores = evaluate(policy, world, args.eval_episodes, args.seed)
                summary[mode] = {k: scores[k] for k in ("episodes", "deliveries_mean", "deliveries_std",
                                                        "collisions_mean", "team_reward_mean")}
        algo.stop()
    finally:
        if ours:
            ray.shutdown()
    if args.json:
        print(json.dumps({**summary, "history": history}))
    else:
        print(f"Ray and the algorithm started in {summary['startup_s']} s; {len(summary['agents'])} robots played "
              f"{summary['module_steps']} module steps; modules trained: {summary['modules_trained']}")
        for mode in ("greedy", "sampled") if args.eval_episodes else ():
            g = summary[mode]
            print(f"{mode}, {g['episodes']} episodes: deliveries/episode {g['deliveries_mean']:.2f} "
                  f"± {g['deliveries_std']:.2f}, collisions/episode {g['collisions_mean']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
