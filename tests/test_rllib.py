"""examples/rllib_ppo.py (issue 12): RLlib's PPO trains our PettingZoo world with one module shared by every robot,
on a local Ray (num_cpus=2) that is shut down when main returns; a bad flag exits 2 before Ray starts."""
import json
import math

import pytest

pytest.importorskip("ray.rllib", reason="Ray RLlib is not installed (pip install -r requirements-research.txt)")

import ray  # noqa: E402

from examples import rllib_ppo  # noqa: E402


@pytest.mark.slow
def test_one_tiny_iteration_trains_the_shared_module_and_shuts_ray_down(capsys):
    code = rllib_ppo.main(["--robots", "2", "--layout", "classic", "--iterations", "1", "--batch", "200",
                           "--env-runners", "1", "--envs-per-runner", "2", "--eval-episodes", "2", "--json"])
    assert code == 0
    assert not ray.is_initialized()  # no lingering local Ray
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["iteration"] == 1 and out["env_steps"] >= 200
    assert out["agent_steps"] == 2 * out["env_steps"] and out["agent_steps_per_s"] > 0
    assert math.isfinite(out["episode_return_mean"])  # 2 envs x 100 steps: whole episodes ended
    assert out["deliveries_mean"] >= 0
    # every agent's steps were played by the one shared module, and only it was trained
    assert out["agents"] == ["robot_0", "robot_1"]
    assert out["module_steps"] == {"shared": out["agent_steps"]}
    assert out["modules_trained"] == ["shared"]
    assert {rllib_ppo.policy_mapping_fn(agent) for agent in out["agents"]} == {rllib_ppo.MODULE}
    for mode in ("greedy", "sampled"):  # the trained module played our own episodes, both ways
        played = out[mode]
        assert played["episodes"] == 2 and played["deliveries_mean"] >= 0 and math.isfinite(played["team_reward_mean"])


@pytest.mark.parametrize("flags, named", [(["--robots", "0"], "--robots"), (["--iterations", "x"], "--iterations"),
                                          (["--layout", "nowhere"], "--layout")])
def test_a_bad_flag_exits_2_naming_it_before_ray_starts(flags, named, capsys):
    with pytest.raises(SystemExit) as exited:
        rllib_ppo.main(flags)
    assert exited.value.code == 2
    assert named in capsys.readouterr().err
    assert not ray.is_initialized()
