"""The live app against the second round of attacks (issue 26), all on 127.0.0.1: each attack is refused or
harmless, and a good request from the same client is served after it."""
import shutil

import httpx
import pytest
from conftest import serve_app
from starlette.middleware import Middleware

from appkit.server.cache import UploadRoom, cache_bytes

pytestmark = pytest.mark.slow  # a live server under attack

ROOM = 4 * 2**20  # the cache's room for uploads in this server, over what it holds at its start
PART = 2**20  # one file of the many in one upload


@pytest.fixture(scope="module")
def app(shipped_dir, free_port, tmp_path_factory):
    import gradio.utils

    models = tmp_path_factory.mktemp("round-two-models")
    for path in shipped_dir.glob("*.pt"):
        shutil.copyfile(path, models / path.name)
    folder = gradio.utils.get_upload_folder()
    cap = cache_bytes(folder) + ROOM
    room = [Middleware(UploadRoom, max_bytes=cap, folder=folder, check_every_s=0)]
    with serve_app(models, free_port, app_kwargs={"middleware": room}) as url:
        yield url, folder, cap


def test_one_upload_of_many_files_is_cut_off_at_the_caches_cap(app):
    url, folder, cap = app
    files = [("files", (f"part{i}.bin", b"x" * PART)) for i in range(3 * ROOM // PART)]  # three times the room
    refused = httpx.post(url + "gradio_api/upload", files=files, timeout=60)
    assert refused.status_code == 507 and "room for uploads" in refused.text
    assert cache_bytes(folder) <= cap + PART  # within its cap plus one file (it held 1,007 MiB of a 60 MiB cap)
    good = httpx.post(url + "gradio_api/upload", files={"files": ("model.pt", b"y" * 1000)}, timeout=30)
    assert good.status_code == 200 and good.json()[0].endswith("model.pt")  # the room came back
