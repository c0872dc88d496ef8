"""agents.policies.make_policy, the one factory: checkpoints by path, by loaded pair or from a folder of shipped
models, the collision shield, and that nothing outside agents/ builds a learned policy or names a shipped file."""
from pathlib import Path

import pytest
from conftest import copy_view_models, tiny_checkpoint

from agents.learners.checkpoint import CheckpointError, load_checkpoint
from agents.learners.ippo_policy import IPPOPolicy
from agents.planning.shield import ShieldedPolicy
from agents.policies import SHIPPED, make_policy, shipped_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def test_a_shielded_view_policy_comes_from_the_folder_named(tmp_path):
    folder = copy_view_models(tmp_path)
    shield_trained = load_checkpoint(folder / SHIPPED["shielded"])[1]
    for policy in (make_policy("view", seed=3, shield=True, folder=folder), make_policy("shielded", folder=folder)):
        assert isinstance(policy, ShieldedPolicy) and policy.name == "shielded"
        assert policy.learned.name == "view" and policy.learned.metadata == shield_trained
    bare = make_policy("view", folder=folder)
    assert isinstance(bare, IPPOPolicy) and bare.metadata == load_checkpoint(folder / SHIPPED["view"])[1]
    with pytest.raises(CheckpointError):  # the folder is the one read: an empty one has no model
        make_policy("shielded", folder=tmp_path / "empty")


def test_a_learned_policy_takes_a_path_or_the_loaded_pair_and_the_shield(tmp_path):
    path = tiny_checkpoint(tmp_path / "m.pt", arch="shared")
    by_path = make_policy("ippo", checkpoint=str(path), shield=True, seed=1)
    assert isinstance(by_path, ShieldedPolicy) and isinstance(by_path.learned, IPPOPolicy)
    model, meta = load_checkpoint(path)
    by_pair = make_policy("ippo", checkpoint=(model, meta), deterministic=True)
    assert by_pair.model is model and by_pair.deterministic and by_pair.name == "ippo"  # the caller's copy, as is
    with pytest.raises(CheckpointError, match="needs a model trained with a view"):  # a 13-number model
        make_policy("view", checkpoint=(model, meta))


def test_the_planners_refuse_the_shield():
    with pytest.raises(ValueError, match="collision shield ranks a learned policy's moves"):
        make_policy("pibt", shield=True)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("telepathy", shield=True)


def test_a_shipped_file_is_named_in_one_place(tmp_path):
    assert shipped_checkpoint("independent", tmp_path, robots=4) == tmp_path / "ippo-classic-4.pt"
    assert shipped_checkpoint("view") == ROOT / "assets" / "checkpoints" / "view.pt"


def test_nothing_outside_agents_builds_a_learned_policy_and_the_app_names_no_shipped_file():
    names = [name.split("{")[0] for name in SHIPPED.values()]  # 'ippo-classic-' for the per-robot-count files
    app = [ROOT / "app.py", *(ROOT / "appkit").rglob("*.py")]
    for path in [*app, *(ROOT / "benchmarks").rglob("*.py"), *(ROOT / "examples").rglob("*.py")]:
        text = path.read_text()
        assert "IPPOPolicy" not in text and "ShieldedPolicy" not in text, path
        assert path not in app or not [name for name in names if name in text], path
