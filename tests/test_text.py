"""Text from outside, shown safely (issue 15): Markdown escaped, toasts HTML-escaped, server paths cut."""
from appkit.text import SHOWN_CHARS, failure, in_error, plain


def test_markdown_from_a_file_shows_as_its_characters():
    text = plain("![x](http://127.0.0.1:9/hit) <img src=x> **bold** `code`\nsecond line")
    for markup in ("![", "](", "<img", "**", "`c"):
        assert markup not in text.replace("\\", "") or f"\\{markup[0]}" in text
    assert "\n" not in text and text.count("\\") >= 10


def test_names_are_cut_to_a_label():
    assert len(plain("a" * 10_000)) == SHOWN_CHARS and len(in_error("b" * 10_000)) <= 4 * SHOWN_CHARS


def test_a_toast_gets_no_tags():
    assert in_error("<img src=http://127.0.0.1:9/x>") == "&lt;img src=http://127.0.0.1:9/x&gt;"


def test_failures_name_no_server_paths():
    said = failure(OSError(28, "No space left on device", "/tmp/warehouse-sessions-0/123/456-abc/ippo-run3.pt"))
    assert said == "OSError: [Errno 28] No space left on device: 'ippo-run3.pt'"
    assert "/work" not in failure(RuntimeError("in /work/main/.venv/lib/python3.11/site-packages/torch/nn.py"))
