"""The paper's CNN (agents.learners.networks.ImageEncoder) under every architecture: output shapes for each robot count,
weights counted by arithmetic, one CNN per independent robot that no other robot's image reaches, checkpoints
that keep and check the image, and training on image observations."""
import numpy as np
import pytest
import torch

from agents.learners.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from agents.learners.ippo_policy import IPPOPolicy
from agents.learners.networks import ARCHS, CONV_WIDTHS, ImageEncoder, make_network, parameter_count, pooled_side
from agents.learners.trainer import TrainConfig, Trainer
from warehouse.engine import Engine, WorldConfig
from warehouse.view import image_observation_size

SHAPES = [(4, 12, 12), (4, 20, 20), (4, 3, 3), (4, 6, 9)]


def network(arch, robots, image, hidden=16, scalars=3):
    obs_size = scalars + image[0] * image[1] * image[2]
    return make_network(arch, None if arch == "shared" else robots, obs_size, hidden, image), obs_size


@pytest.mark.parametrize("image", SHAPES)
@pytest.mark.parametrize("robots", [1, 2, 3, 4])
@pytest.mark.parametrize("arch", ARCHS)
def test_every_architecture_reads_images_for_every_robot_count(arch, robots, image):
    torch.manual_seed(0)
    model, obs_size = network(arch, robots, image)
    logits, values = model(torch.randn(5, robots, obs_size))
    learners, actions = (1, 5 ** robots) if arch == "central" else (robots, 5)
    assert logits.shape == (5, learners, actions) and values.shape == (5, learners)
    assert torch.isfinite(logits).all() and torch.isfinite(values).all()
    n = None if arch == "shared" else robots
    assert parameter_count(arch, n, obs_size, 16, image) == sum(p.numel() for p in model.parameters())


def test_pooling_keeps_a_cell_of_an_odd_side_and_the_encoder_output_is_its_size():
    assert [pooled_side(s) for s in (1, 2, 3, 4, 5, 12, 20)] == [1, 1, 1, 1, 2, 3, 5]
    encoder = ImageEncoder((4, 12, 12), 3 + 4 * 144)
    out = encoder(torch.zeros(2, 3, 3 + 4 * 144))
    assert out.shape == (2, 3, encoder.out_size) and encoder.out_size == 3 + CONV_WIDTHS[-1] * 3 * 3


def test_the_robots_own_numbers_pass_beside_the_cnn_untouched():
    encoder = ImageEncoder((4, 6, 6), 7 + 4 * 36)
    obs = torch.randn(3, 2, 7 + 4 * 36)
    assert torch.equal(encoder(obs)[..., :7], obs[..., :7])


@pytest.mark.parametrize("arch", ["independent", "team-obs"])
def test_each_independent_robot_has_its_own_cnn(arch):
    """Robot 1's outputs do not move when robot 0's image changes (independent: nothing of robot 0 reaches it;
    team-obs: only robot 0's position does), nor when robot 0's CNN weights change; robot 0's do."""
    torch.manual_seed(1)
    model, obs_size = network(arch, 2, (4, 6, 6))
    obs = torch.randn(4, 2, obs_size)
    changed = obs.clone()
    changed[:, 0, 3:] = torch.randn(4, obs_size - 3)  # robot 0's image only, not its (row, col, status)
    before, after = model(obs)[0], model(changed)[0]
    assert torch.equal(before[:, 1], after[:, 1]) and not torch.allclose(before[:, 0], after[:, 0])
    with torch.no_grad():  # the first convolution's rows of robot 0 (group 0: its first output channels)
        model.encoder.trunk[0].weight[:CONV_WIDTHS[0]] += 0.5
    moved = model(obs)[0]
    assert torch.equal(moved[:, 1], before[:, 1]) and not torch.allclose(moved[:, 0], before[:, 0])


def test_per_robot_gradient_clipping_clips_each_robots_cnn_on_its_own():
    from agents.learners.networks import clip_grad_norm_per_robot

    model, obs_size = network("independent", 2, (4, 6, 6))
    logits, values = model(torch.randn(8, 2, obs_size))
    (logits[:, 0].sum() * 1000 + logits[:, 1].sum() * 1e-3).backward()
    conv, width = model.encoder.trunk[0].weight.grad, CONV_WIDTHS[0]
    before = conv.clone()
    norms = clip_grad_norm_per_robot(model, 0.5)
    assert norms[0] > 0.5 > norms[1] > 0
    assert conv[:width].norm() <= 0.5 + 1e-5  # robot 0's CNN rows were scaled down...
    torch.testing.assert_close(conv[:width], before[:width] * 0.5 / norms[0], rtol=1e-4, atol=0)
    assert torch.equal(conv[width:], before[width:])  # ...robot 1's left as they were


@pytest.mark.parametrize("arch", ARCHS)
def test_an_image_model_checkpoint_keeps_its_image_and_refuses_another_world(tmp_path, arch):
    image = (4, 12, 12)
    model, obs_size = network(arch, 2, image)
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, layout="paper12", solver_features=False, training_steps=5, image=image)
    loaded, meta = load_checkpoint(path)
    assert meta["image"] == [4, 12, 12]
    x = torch.randn(3, 2, obs_size)
    torch.testing.assert_close(loaded(x)[0], model(x)[0])
    with pytest.raises(CheckpointError, match="checkpoint reads a 12x12 image, the world gives no image"):
        load_checkpoint(path, image=None)
    with pytest.raises(CheckpointError, match="checkpoint reads a 12x12 image, the world gives a 9x16 image"):
        load_checkpoint(path, image=(4, 9, 16))


def test_metadata_that_lies_about_the_image_is_refused(tmp_path):
    model, _ = network("shared", 2, (4, 12, 12))
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, layout="paper12", solver_features=False, training_steps=5, image=(4, 12, 12))
    payload = torch.load(path, weights_only=True)
    for image, words in (([4, 200, 200], "at most 4,096 cells"), ([3, 12, 12], "must be \\[4, H, W\\]"),
                         ([4, 12, 16], "obs_size 579 but")):
        payload["metadata"]["image"] = image
        torch.save(payload, tmp_path / "lie.pt")
        with pytest.raises(CheckpointError, match=words):
            load_checkpoint(tmp_path / "lie.pt")


@pytest.mark.parametrize("arch", ARCHS)
def test_a_run_trains_on_images_and_its_policy_drives_the_same_world(tmp_path, arch):
    config = TrainConfig(task="cleaning", layout="clean-6x6-w4-d10", max_steps=None, n_robots=2, arch=arch,
                         image=True, solver_features=True, n_envs=4, rollout_steps=16, minibatches=2, epochs=1,
                         total_timesteps=128, hidden=16, torch_threads=1)
    trainer = Trainer(config)
    records = list(trainer.run())
    assert records and records[-1]["timesteps"] == 128 and trainer.engine.obs_size == image_observation_size(6, 6, True)
    meta = trainer.save(tmp_path / "m.pt")
    assert meta["image"] == [4, 6, 6]
    model, meta = load_checkpoint(tmp_path / "m.pt")
    policy = IPPOPolicy(model, meta)
    engine = Engine(WorldConfig(n_robots=2, layout="clean-6x6-w4-d10", task="cleaning", max_steps=None, image=True,
                                solver_features=True), n_envs=3)
    actions = policy.act(engine)
    assert actions.shape == (3, 2) and ((actions >= 0) & (actions < 5)).all()
    plain = Engine(WorldConfig(n_robots=2, layout="clean-6x6-w4-d10", task="cleaning", max_steps=None,
                               solver_features=True), n_envs=3)
    with pytest.raises(CheckpointError, match="image"):
        policy.act(plain)


def test_image_and_view_together_are_refused_by_the_config():
    with pytest.raises(ValueError, match="image"):
        TrainConfig(task="cleaning", layout="paper12", max_steps=None, image=True, view=5, arch="shared").validate()
    assert np.isfinite(TrainConfig(task="cleaning", layout="paper12", max_steps=None, image=True).validate().lr)
