"""POGEMA itself, as an oracle our tests talk to (run by the interpreter of a venv that has `pogema`, which
cannot share ours: it pins pydantic 1). One JSON object a line on stdin, one answer a line on stdout:
  {"map": TEXT, "agents": N, "seed": S, "steps": T}  -> starts: {"positions": [[r, c]...], "goals": [[r, c]...]}
  {"actions": [a0, a1, ...]}                          -> after the step: positions, goals, rewards
Positions and goals are in map coordinates (POGEMA's border taken off)."""
import json
import sys

from pogema import GridConfig, pogema_v0


def state(env, rewards=None):
    grid = env.grid
    r = grid.config.obs_radius
    answer = {"positions": [[int(x) - r, int(y) - r] for x, y in grid.positions_xy],
              "goals": [[int(x) - r, int(y) - r] for x, y in grid.finishes_xy]}
    if rewards is not None:
        answer["rewards"] = [float(v) for v in rewards]
    return answer


def main():
    env = None
    for line in sys.stdin:
        ask = json.loads(line)
        if "map" in ask:
            config = GridConfig(map=ask["map"], num_agents=ask["agents"], seed=ask["seed"], on_target="restart",
                                collision_system="soft", max_episode_steps=ask["steps"], observation_type="POMAPF")
            env = pogema_v0(grid_config=config)
            env.reset()
            answer = state(env)
        else:
            _, rewards, _, _, _ = env.step(list(ask["actions"]))
            answer = state(env, rewards)
        print(json.dumps(answer), flush=True)


if __name__ == "__main__":
    main()
