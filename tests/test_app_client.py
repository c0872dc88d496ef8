"""The live app through gradio_client: streaming, sessions kept apart, cancel, the named endpoints."""
import time
from pathlib import Path

import pytest
from conftest import client, copy_view_models, read_records, serve_app, sim_args, train_args, wait_done
from PIL import Image

from appkit import settings

pytestmark = pytest.mark.slow  # a live server through gradio_client


@pytest.fixture(scope="module")
def app_url(shipped_dir, free_port, tmp_path_factory):
    import shutil

    models = copy_view_models(tmp_path_factory.mktemp("client-models"))  # the test models and the view models
    for path in shipped_dir.glob("*.pt"):
        shutil.copyfile(path, models / path.name)
    # two training slots whatever WAREHOUSE_MAX_TRAININGS says: two clients train at once below
    with serve_app(models, free_port, training_slots=2) as url:
        yield url


def test_client_simulate_frames_arrive_one_by_one(app_url):
    submitted = time.perf_counter()
    job = client(app_url).submit(**sim_args(), api_name="/simulate")
    arrivals, images = [], []
    for output in job:
        arrivals.append(time.perf_counter())
        if isinstance(output[0], str):
            images.append(Path(output[0]).read_bytes())
    assert len(images) == 16  # step 0 and each of the 15 steps, every one delivered
    assert len(set(images)) >= 12  # they show the robots moving
    # paced at the 10 fps asked: the server sends frame k no sooner than k / 10 s after step 0, so the last one
    # cannot arrive within 1.5 s of the request (under load the client may read several frames at once, so the
    # gaps between arrivals are not checked: they are benchmarks.browser's figures)
    assert arrivals[len(images) - 1] - submitted >= 15 / 10
    assert "step** 15 / 15" in job.outputs()[-1][1]


@pytest.mark.parametrize("strategy", ["PIBT planner", settings.VIEW_STRATEGY])
def test_client_plays_a_thousand_robots_on_the_fulfilment_floor(app_url, strategy):
    started = time.perf_counter()
    job = client(app_url).submit(**sim_args(strategy=strategy, robots=1000, layout="fulfilment", steps=30, fps=30),
                                 api_name="/simulate")
    frames = [Image.open(output[0]) for output in job if isinstance(output[0], str)]
    assert len(frames) == 31 and frames[-1].size[0] >= 800  # every frame, 8 px a cell at least
    counters = job.outputs()[-1][1]
    assert "step** 30 / 30" in counters
    assert strategy != "PIBT planner" or "**collisions** 0 " in counters  # PIBT plans around every collision
    assert time.perf_counter() - started < 180  # bounded: a few seconds when the server keeps up


def test_client_train_streams_records_and_cancel_ends_it_keeping_the_model(app_url):
    c = client(app_url)
    job = c.submit(**train_args(), api_name="/train")
    records = read_records(job, 3)
    assert [r["update"] for r in records[:3]] == [1, 2, 3] and records[2]["timesteps"] == 3 * 800
    job.cancel()
    deadline = time.time() + 5
    while job.status().code.name != "CANCELLED" and time.time() < deadline:
        time.sleep(0.05)
    assert job.status().code.name == "CANCELLED"
    time.sleep(0.5)  # a message already on its way may still land
    count = len(job.outputs())
    time.sleep(1.0)
    assert len(job.outputs()) == count  # nothing more streams: at ~0.05 s an update, 20 would have come
    # the model trained so far is this client's session model
    result = c.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=2, steps=10, fps=30), api_name="/simulate")
    assert "independent model" in result[2]


def test_two_clients_train_at_once_without_sharing_anything(app_url):
    a, b = client(app_url), client(app_url)
    job_a = a.submit(**train_args(robots=2, arch="independent IPPO"), api_name="/train")
    job_b = b.submit(**train_args(robots=3, arch="shared", seed=5), api_name="/train")
    rec_a, rec_b = read_records(job_a, 3), read_records(job_b, 3)
    assert "2 robots" in job_a.outputs()[0][0] and "3 robots" in job_b.outputs()[0][0]
    a.predict(api_name="/stop_training")  # stops a's run only
    deadline = time.time() + 10
    while not job_a.done() and time.time() < deadline:
        time.sleep(0.05)
    assert job_a.done() and job_a.outputs()[-1][0].startswith("Stopped by you")
    seen_b = len(read_records(job_b, 1))
    assert not job_b.done() and len(read_records(job_b, seen_b + 2)) >= seen_b + 2  # b goes on
    job_b.cancel()
    # each session kept its own model
    assert "runs 2 robots" in a.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=5, steps=10, fps=30),
                                        api_name="/simulate")[2]
    assert "shared model" in b.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=5, steps=10, fps=30),
                                       api_name="/simulate")[2]


def test_client_benchmark_and_gif_endpoints(app_url):
    c = client(app_url)
    c.predict(**sim_args(steps=10, fps=30), api_name="/simulate")
    with Image.open(c.predict(api_name="/make_gif")) as gif:
        assert gif.n_frames > 5
    _, table, notes, floors = c.predict(2, "classic", 0, 2, 10, 0, api_name="/benchmark")
    assert [row[0] for row in table["data"]][:4] == ["Random", "Greedy", "BFS solver", "PIBT planner"]
    assert [f["caption"] for f in floors] == [row[0] for row in table["data"]]  # a heat map pair per strategy


def test_trainings_on_other_threads_do_not_block_a_simulation(app_url):
    c = client(app_url)
    job = c.submit(**train_args(budget=30), api_name="/train")
    read_records(job, 1)
    start = time.perf_counter()
    first = next(iter(client(app_url).submit(**sim_args(steps=10, fps=30), api_name="/simulate")))
    # long before the 30 s training ends (a simulation queued behind it would wait for all of it)
    assert isinstance(first[0], str) and time.perf_counter() - start < 15
    job.cancel()


def test_a_trainer_failing_in_one_session_leaves_the_others_running(app_url, monkeypatch):
    from agents.learners.trainer import Trainer

    real = Trainer.train_step

    def step(self):  # the run with seed 13 breaks at its third update; every other run is untouched
        if self.config.seed == 13 and self.updates == 2:
            raise RuntimeError("injected fault")
        return real(self)
    monkeypatch.setattr(Trainer, "train_step", step)
    healthy, broken = client(app_url), client(app_url)
    job_ok = healthy.submit(**train_args(seed=1), api_name="/train")
    read_records(job_ok, 1)
    job_bad = broken.submit(**train_args(seed=13), api_name="/train")
    wait_done(job_bad)
    final = job_bad.outputs()[-1][0]
    assert "the trainer failed (RuntimeError: injected fault)" in final and "(1,600 timesteps, 2 updates)" in final
    seen = len(read_records(job_ok, 1))
    assert not job_ok.done() and len(read_records(job_ok, seen + 3)) >= seen + 3  # the other run goes on
    played = broken.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=2, steps=10, fps=30),
                            api_name="/simulate")
    assert "1,600 training steps" in played[2]  # the broken session's last good model
    healthy.predict(api_name="/stop_training")
    wait_done(job_ok)
    assert job_ok.outputs()[-1][0].startswith("Stopped by you")


def test_client_shield_flag_of_simulate_and_train(app_url):
    from gradio_client.exceptions import AppError

    c = client(app_url)
    view = settings.VIEW_STRATEGY
    played = c.predict(**sim_args(strategy=view, robots=16, steps=30, fps=30, shield=True), api_name="/simulate")
    row = dict(zip(played[3]["headers"], played[3]["data"][0]))
    assert row["strategy"] == view + " + shield" and row["collisions"] == 0 and row["robots"] == 16
    assert "Collision shield on" in played[2]
    with pytest.raises(AppError, match="collision shield must be true or false"):
        c.predict(**sim_args(strategy=view, shield="maybe"), api_name="/simulate")
    with pytest.raises(AppError, match="train through the collision shield must be true or false"):
        c.predict(**train_args(shield="maybe"), api_name="/train")
    # a view model trained here through the shield plays a bigger fleet on another map
    job = c.submit(**train_args(robots=3, arch=settings.VIEW_ARCH, budget_kind="timesteps", budget=800, shield=True),
                   api_name="/train")
    wait_done(job)
    assert job.outputs()[-1][0].startswith("Done")
    played = c.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=10, layout="wide", steps=10, fps=30),
                       api_name="/simulate")
    assert "7x7 view model" in played[2] and dict(zip(played[3]["headers"], played[3]["data"][0]))["robots"] == 10


def test_client_fleet_curve_endpoint(app_url):
    result = client(app_url).predict(family="classic", robots=[2, 4], episodes=2, seed=0, api_name="/fleet_curve")
    plot, table, notes = result
    assert "2 of 2 fleet sizes done" in notes and plot  # the figure, served as a picture
    rows = [dict(zip(table["headers"], r)) for r in table["data"]]
    assert [r["robots"] for r in rows] == [2] * 4 + [4] * 4
    assert {r["strategy"] for r in rows} >= {"PIBT planner", settings.VIEW_STRATEGY + " + shield"}


def test_an_ordinary_input_error_leaves_no_traceback_in_the_servers_log(app_url, capfd):
    from gradio_client.exceptions import AppError

    c = client(app_url)
    capfd.readouterr()
    with pytest.raises(AppError, match="robots must be from 2 to 1,000, got 1,001"):
        c.predict(**sim_args(robots=1001), api_name="/simulate")
    with pytest.raises(AppError, match="robots: layout 'classic': 99 robots do not fit on its 80 free cells"):
        c.predict(**sim_args(robots=99), api_name="/simulate")
    with pytest.raises(AppError, match="needs a model trained in this session"):
        c.predict(**sim_args(strategy=settings.SESSION_STRATEGY), api_name="/simulate")
    with pytest.raises(AppError, match="lr must be from"):
        c.predict(**train_args(lr=5), api_name="/train")
    time.sleep(0.3)
    assert "Traceback" not in capfd.readouterr().err  # said to the user; nothing for the operator to read
