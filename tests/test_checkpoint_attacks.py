"""Hostile model files (issue 15): each is refused quickly with a CheckpointError, and a good file from
the same place still loads. The bombs are small here, the mechanism the same as the reported ones."""
import io
import time
import zipfile

import pytest
import torch

from agents.learners import checkpoint
from agents.learners.checkpoint import MAX_HIDDEN, MAX_MODEL_ROBOTS, CheckpointError, load_checkpoint, save_checkpoint
from agents.learners.networks import make_network

# the bar for refusing a hostile file is 2 s, a figure `python -m benchmarks.hardening bombs` measures; a test
# on a loaded machine bounds it only where a runaway would cross (a bomb inflated, a check quadratic in the keys)
REFUSE_SECONDS = 30.0


def good_file(tmp_path, arch="independent", n_robots=4):
    path = tmp_path / "good.pt"
    save_checkpoint(path, make_network(arch, n_robots, 13, 16), layout="classic", solver_features=False,
                    training_steps=5)
    return path


def tampered(tmp_path, change):
    payload = torch.load(good_file(tmp_path), weights_only=True)
    change(payload)
    path = tmp_path / "bad.pt"
    torch.save(payload, path)
    return path


def rezipped(tmp_path, compression=zipfile.ZIP_STORED, extra=None):
    """The good file's archive written again member by member (deflated, or with an extra member)."""
    data = good_file(tmp_path).read_bytes()
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as source, zipfile.ZipFile(out, "w", compression) as target:
        for member in source.infolist():
            target.writestr(member.filename, source.read(member))
        if extra:
            target.writestr(*extra)
    path = tmp_path / "rezipped.pt"
    path.write_bytes(out.getvalue())
    return path


def zero_tensor_bomb(tmp_path, numel=2**21):
    """A torch file holding a zero tensor, deflated: a few KB that unpack to numel * 4 bytes."""
    raw = io.BytesIO()
    torch.save({"metadata": {}, "state_dict": {"w": torch.zeros(numel)}}, raw)
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw.getvalue())) as source, \
            zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as target:
        for member in source.infolist():
            target.writestr(member.filename, source.read(member))
    path = tmp_path / "bomb.pt"
    path.write_bytes(out.getvalue())
    assert path.stat().st_size * 100 < numel * 4  # it really is a bomb
    return path


def with_metadata(**changes):
    return lambda p: p["metadata"].update(changes)


def with_state(key, tensor):
    return lambda p: p["state_dict"].__setitem__(key, tensor)


ATTACKS = {  # name -> (build the file, what the refusal says)
    "300k robots in 1.5 KB": (lambda t: tampered(t, lambda p: p.update(state_dict={}) or p["metadata"].update(
        n_robots=300_000)), f"'n_robots' must be 1..{MAX_MODEL_ROBOTS}"),
    "2**64 robots": (lambda t: tampered(t, with_metadata(n_robots=2**64)), "'n_robots' must be 1..1024"),
    "hidden 2**62": (lambda t: tampered(t, with_metadata(hidden=2**62)), f"'hidden' must be 1..{MAX_HIDDEN}"),
    "team-obs too big for its file": (lambda t: tampered(t, with_metadata(arch="team-obs", n_robots=1000,
                                                                          hidden=1024)), "cannot be in a file"),
    "training steps 2**70": (lambda t: tampered(t, with_metadata(training_steps=2**70)), "'training_steps' must"),
    "deflated members": (lambda t: rezipped(t, zipfile.ZIP_DEFLATED), "is compressed"),
    "zero-tensor bomb": (zero_tensor_bomb, "is compressed"),
    "a member torch never writes": (lambda t: rezipped(t, extra=("archive/evil.bin", b"x" * 100)),
                                    "torch.save never writes"),
    "sparse weights": (lambda t: tampered(t, with_state("actor.0.bias", torch.zeros(4, 1, 16).to_sparse())),
                       r"must be a float tensor \(dense\)"),
    "float64 1e300": (lambda t: tampered(t, with_state("actor.0.bias", torch.full((4, 1, 16), 1e300,
                                                                                  dtype=torch.float64))),
                      "non-finite values as float32"),
    "markdown in the layout": (lambda t: tampered(t, with_metadata(layout="![x](http://127.0.0.1:9/hit)")),
                               "'layout' must be a layout name"),
    # past MAX_PICKLE_BYTES the pickle is refused before it is read; below it, by what its metadata says
    "a megabyte date": (lambda t: tampered(t, with_metadata(saved_at="9" * 2**20)), "its pickle .* is 1,0"),
    "a long date": (lambda t: tampered(t, with_metadata(saved_at="9" * 100_000)), "'saved_at' must be"),
    "a million unknown keys": (lambda t: tampered(t, lambda p: p["metadata"].update(
        {f"k{i}": 0 for i in range(100_000)})), "its pickle .* bytes"),
    "ten thousand unknown keys": (lambda t: tampered(t, lambda p: p["metadata"].update(
        {f"k{i}": 0 for i in range(10_000)})), "and 9992 more"),
    # 430,000 of them cost ~6 s of the server's CPU (zip directory and unpickling), two at once cut a stream's fps
    "many tiny tensors": (lambda t: tampered(t, lambda p: p["state_dict"].update(
        {f"t{i}": torch.zeros(1) for i in range(3_000)})), "holds 3,01[0-9] members; a checkpoint holds at most 256"),
    "more than 65,535 tensors": (lambda t: tampered(t, lambda p: p["state_dict"].update(
        {f"t{i}": torch.zeros(1) for i in range(70_000)})), "holds 65,535 or more members"),
    # few members, but a pickle of 100,000 names (the reported file: 430,000 of them, 7.7 MB, 4-6 s to unpickle)
    "many keys naming one tensor": (lambda t: tampered(t, lambda p: p["state_dict"].update(
        dict.fromkeys((f"k{i}" for i in range(100_000)), torch.zeros(1)))), "pickle .* is 1,[0-9,]+ bytes"),
}


@pytest.mark.parametrize("name", ATTACKS)
def test_hostile_file_is_refused_fast_then_a_good_file_loads(tmp_path, name):
    build, says = ATTACKS[name]
    path = build(tmp_path)
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match=says) as refused:
        load_checkpoint(path)
    assert time.perf_counter() - start < REFUSE_SECONDS
    assert len(str(refused.value)) < 1000  # quoted values are cut: messages stay readable
    model, _ = load_checkpoint(good_file(tmp_path))
    assert model(torch.zeros(1, 4, 13))[0].shape == (1, 4, 5)


def test_a_compressed_archive_never_reaches_torch_load(tmp_path, monkeypatch):
    path = zero_tensor_bomb(tmp_path)
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("torch.load read a compressed archive"))
    with pytest.raises(CheckpointError, match="compressed"):
        load_checkpoint(path)


def test_any_other_error_while_building_is_a_checkpoint_error(tmp_path, monkeypatch):
    # whatever torch raises on a file we did not foresee must come out as a refusal, never a traceback
    path = good_file(tmp_path)

    def boom(*args, **kwargs):
        raise RuntimeError("Storage size calculation overflowed")
    monkeypatch.setattr(checkpoint, "make_network", boom)
    with pytest.raises(CheckpointError, match=r"not a usable checkpoint \(RuntimeError: Storage size"):
        load_checkpoint(path)


def test_weights_of_all_float_kinds_load_as_float32(tmp_path):
    for dtype in (torch.float16, torch.bfloat16, torch.float64):
        path = tampered(tmp_path, lambda p: p["state_dict"].update(
            {k: v.to(dtype) for k, v in p["state_dict"].items()}))
        model, _ = load_checkpoint(path)
        assert all(p.dtype == torch.float32 for p in model.parameters())


def test_a_saved_model_gets_the_mode_the_umask_gives(tmp_path):
    import os
    old = os.umask(0o022)
    try:
        path = good_file(tmp_path)
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600: others on the machine may read it
