"""POGEMA itself checks our POGEMA arena (warehouse.pogema, the lifelong task, the soft collision rule): it
executes the moves our policy chooses, and after every step our engine's positions, goals and goals reached
equal POGEMA's, robot by robot. `pogema` pins pydantic 1, which Gradio cannot share, so it lives in a venv of
its own, .venv-pogema (made here on first use from requirements-pogema.txt, so the README's test command sets it
up too), and answers over a pipe (tests/oracles/pogema_server.py)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.policies import make_policy
from benchmarks.pogema_published import map_names, map_text
from warehouse.engine import Engine, WorldConfig
from warehouse.pogema import pogema_layout

ROOT = Path(__file__).resolve().parents[1]
POGEMA_PYTHON = Path(os.environ.get("POGEMA_PYTHON", ROOT / ".venv-pogema" / "bin" / "python"))
SERVER = ROOT / "tests" / "oracles" / "pogema_server.py"
READY = POGEMA_PYTHON.parent.parent / ".ready"


def make_pogema_venv() -> str | None:
    """Make .venv-pogema from requirements-pogema.txt (about 30 s, once); None, or why it could not be made."""
    venv = POGEMA_PYTHON.parent.parent
    for command in ([sys.executable, "-m", "venv", "--clear", str(venv)],
                    [str(POGEMA_PYTHON), "-m", "pip", "install", "-q", "-r", str(ROOT / "requirements-pogema.txt")]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=600)
        if done.returncode:
            return f"{' '.join(command[:4])} failed: {done.stderr.strip()[-400:]}"
    READY.write_text("pogema installed\n")  # a venv cut short (a killed pip) has no mark, and is made again
    return None


@pytest.fixture(scope="module")
def pogema():
    why = None if READY.exists() or "POGEMA_PYTHON" in os.environ else make_pogema_venv()
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"the POGEMA oracle's venv could not be made: {why}")
        pytest.skip(f"no POGEMA venv ({why})")
    server = subprocess.Popen([str(POGEMA_PYTHON), str(SERVER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)

    def ask(message: dict) -> dict:
        server.stdin.write(json.dumps(message) + "\n")
        server.stdin.flush()
        return json.loads(server.stdout.readline())

    yield ask
    server.stdin.close()
    server.wait(timeout=30)


def random_moves(seed):
    rng = np.random.default_rng(seed)
    return lambda engine: rng.integers(0, 5, size=(1, engine.n_robots))


def compare(ask, text, name, agents, seed, steps, choose):
    """Play `steps` steps of POGEMA's scenario both here and in POGEMA with the moves `choose(engine)` picks;
    fail at the first step and robot where the two worlds differ."""
    engine = Engine(WorldConfig(n_robots=agents, layout=pogema_layout(text, name), task="lifelong",
                                max_steps=steps + 1, collisions="soft"), n_envs=1, seed=seed)  # no reset meanwhile
    theirs = ask({"map": text, "agents": agents, "seed": seed, "steps": steps})
    reached = 0.0
    for step in range(steps + 1):
        for what, ours in (("positions", engine.positions[0]), ("goals", engine.goals[0])):
            differ = np.flatnonzero((ours != np.array(theirs[what])).any(axis=1))
            assert not len(differ), (f"{name}, {agents} robots, seed {seed}: after step {step} robot {differ[0]}'s "
                                     f"{what[:-1]} is {ours[differ[0]].tolist()} here, "
                                     f"{theirs[what][differ[0]]} in POGEMA")
        if step == steps:
            return reached / steps
        actions = choose(engine)
        result = engine.step(actions)
        theirs = ask({"actions": [int(a) for a in np.asarray(actions)[0]]})
        np.testing.assert_array_equal(result.delivered[0], np.array(theirs["rewards"]) > 0,
                                      err_msg=f"{name}: goals reached at step {step + 1}")
        reached += float(result.delivered.sum())


@pytest.mark.parametrize("name, agents, seed", [("wfi_warehouse", 32, 0), ("wfi_warehouse", 96, 5),
                                                ("wfi_warehouse", 192, 127), ("wfi_warehouse-2024-09", 32, 3),
                                                ("wfi_warehouse-2024-09", 192, 126)])
def test_pibt_on_the_warehouse_plays_pogemas_own_scenario(pogema, name, agents, seed):
    pibt = make_policy("pibt", seed=0)
    throughput = compare(pogema, map_text(name), name, agents, seed, 96, pibt.act)
    assert throughput > 0  # goals were reached, so the goal stream itself was compared


@pytest.mark.parametrize("name, agents, seed", [("wfi_warehouse", 32, 1), ("wfi_warehouse", 192, 2),
                                                ("wfi_warehouse-2024-09", 192, 4)])
def test_random_moves_collide_and_resolve_as_pogemas_soft_rule(pogema, name, agents, seed):
    compare(pogema, map_text(name), name, agents, seed, 48, random_moves(seed))


@pytest.mark.parametrize("experiment", ["01-random", "02-mazes"])
def test_the_random_and_maze_maps_play_as_in_pogema(pogema, experiment):
    """Maps without markers: POGEMA's component placement and per-area goals."""
    for name in map_names(experiment)[:3]:
        text = map_text(name)
        compare(pogema, text, name, 24, 0, 64, make_policy("pibt", seed=0).act)
        compare(pogema, text, name, 48, 0, 32, random_moves(7))
