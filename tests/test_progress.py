"""Every long benchmark command says what it is doing as it goes: plain lines on stderr, each with the
seconds since the command began, flushed at once and never a carriage return (a CI log keeps them all);
stdout keeps only the result (one JSON object with --json)."""
import json
import re

import pytest

from agents.experiments.coordination import Family
from benchmarks import ablation, coordination, quality, speed

STAMP = re.compile(r"^\[\s*\d+\.\d s\] +\S")


def progress_lines(err: str) -> list[str]:
    assert "\r" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and all(STAMP.match(line) for line in lines), lines
    seconds = [float(line[1:line.index(" s]")]) for line in lines]
    assert seconds == sorted(seconds)
    return lines


def test_speed_says_each_stage_before_and_after_it(monkeypatch, capsys):
    measured = []
    for name in ("engine_agent_steps_per_s", "pettingzoo_agent_steps_per_s", "train_agent_steps_per_s",
                 "render_ms_per_frame", "planner_us_per_robot_step"):
        monkeypatch.setattr(speed, name, lambda *a, name=name, **k: measured.append(name) or 1234.5)
    monkeypatch.setattr(speed, "view_training_figures", lambda: {"train_16_robots_view": 99})
    monkeypatch.setattr(speed, "SCALING", [(4, "classic", 2), (8, "classic", 2)])
    assert speed.main(["--json"]) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert result["env_agent_steps_per_s"] == 1234 and result["train_16_robots_view"] == 99
    assert [row["robots"] for row in result["scaling"]] == [4, 8]
    lines = progress_lines(err)
    stages = speed.stages()
    for number, (_, label, _) in enumerate(stages, 1):
        start = next(i for i, line in enumerate(lines) if f"] {number} of {len(stages)}: {label}" in line)
        assert label in lines[start + 1] or "scaling:" in lines[start + 1]  # its result (or its first row) follows
    assert "1,234" in err and sum("scaling: " in line for line in lines) == 2
    assert lines[-1].split("] ")[1].startswith("done in")


def test_quality_says_each_row(shipped_dir, capsys):
    assert quality.main(["--robots", "2", "--episodes", "2", "--steps", "10", "--checkpoints", str(shipped_dir),
                         "--json"]) == 0
    out, err = capsys.readouterr()
    rows = json.loads(out)["rows"]
    lines = progress_lines(err)
    assert len(lines) == len(rows) and all("deliveries and" in line for line in lines)
    assert "pibt, 2 robots" in lines[3]


def test_coordination_says_each_point_with_json_too(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(coordination.FAMILIES, "tiny", Family("tiny", ("classic",), (2, 3), 10))
    assert coordination.main(["--families", "tiny", "--policies", "pibt", "bfs", "--episodes", "2",
                              "--out", str(tmp_path), "--json"]) == 0
    out, err = capsys.readouterr()
    assert len(json.loads(out)["rows"]) == 4
    assert len(progress_lines(err)) == 4


def test_ablation_says_each_variant_while_it_trains(tmp_path, monkeypatch, capsys):
    pytest.importorskip("torch")
    two = dict(list(ablation.variants().items())[:2])  # all, and one plane left out
    monkeypatch.setattr(ablation, "variants", lambda: two)
    monkeypatch.setattr(ablation, "PROGRESS_EVERY_S", 0.0)
    assert ablation.main(["--seconds", "0.3", "--layouts", "classic", "--robots", "2", "--envs", "2",
                          "--eval", "classic:2", "--episodes", "1", "--steps", "5", "--out", str(tmp_path),
                          "--json"]) == 0
    out, err = capsys.readouterr()
    assert len(json.loads(out)["rows"]) == 4
    lines = progress_lines(err)
    first = next(i for i, line in enumerate(lines) if "variant 1 of 2: all, training for 0.3 s" in line)
    trained = next(i for i, line in enumerate(lines) if "all: trained" in line)
    assert first < trained and any("of 0.3 s" in line for line in lines[first + 1:trained])  # said while training
    assert any(f"variant 2 of 2: {list(two)[1]}" in line for line in lines)
