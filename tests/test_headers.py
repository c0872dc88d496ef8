"""Who may frame the app and read it from another origin (appkit.server.headers)."""
import asyncio

from appkit.server import headers


def test_only_the_app_frames_itself_and_on_a_space_the_spaces_page_too(monkeypatch):
    monkeypatch.delenv("SPACE_ID", raising=False)
    assert headers.frame_ancestors() == "'self'"
    monkeypatch.setenv("SPACE_ID", "someone/warehouse")  # Spaces set it: their page frames the app
    assert headers.frame_ancestors() == "'self' https://huggingface.co"


def test_every_response_says_who_may_frame_it_over_what_the_app_said(monkeypatch):
    monkeypatch.delenv("SPACE_ID", raising=False)

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"x-frame-options", b"ALLOWALL"), (b"content-type", b"text/plain")]})

    sent = []

    async def send(message):
        sent.append(message)

    asyncio.run(headers.FramedByOwn(app)({"type": "http", "headers": []}, None, send))
    said = dict(sent[0]["headers"])
    assert said[b"content-security-policy"] == b"frame-ancestors 'self'" and said[b"x-frame-options"] == b"SAMEORIGIN"
    assert said[b"content-type"] == b"text/plain" and len(sent[0]["headers"]) == 3


def test_gradios_cors_answers_only_the_apps_own_origin():
    from gradio import route_utils
    from starlette.datastructures import Headers

    headers.own_origin_only()
    check = route_utils.CustomCORSMiddleware.is_valid_origin

    def valid(origin, host):
        return check(None, Headers({"origin": origin, "host": host}))

    assert valid("http://127.0.0.1:7860", "127.0.0.1:7860") and valid("https://Me.hf.space", "me.hf.space")
    assert not valid("http://localhost:9999", "localhost:7860")  # another local app's page (Gradio allowed it)
    assert not valid("http://127.0.0.1:9999", "127.0.0.1:7860") and not valid("null", "127.0.0.1:7860")
    assert not valid("https://elsewhere.example", "me.hf.space")  # (Gradio allowed any, deployed)
