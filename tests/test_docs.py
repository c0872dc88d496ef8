"""The README stays a screen or two and links every page of docs/; every relative link in them leads somewhere."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def anchors(path: Path) -> set[str]:
    """GitHub's anchors for a page's headings: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"^#{1,6} (.+)$", text, flags=re.M)}


def test_the_readme_fits_a_screen_or_two_and_keeps_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert text.startswith("---\ntitle: MARL Warehouse Coordinator\n")  # the Space's header
    assert "\npython -m pip install -r requirements-dev.txt && python -m pytest -q -n 2 --dist loadfile\n" in text
    assert "\npython -m pip install -r requirements.txt && python app.py\n" in text


def test_the_readme_links_every_page_of_the_docs():
    text = (ROOT / "README.md").read_text()
    missing = [p.name for p in (ROOT / "docs").glob("*.md") if f"](docs/{p.name})" not in text]
    assert not missing


def test_every_relative_link_leads_to_a_file_and_a_heading():
    broken = []
    for page in PAGES:
        for target in LINK.findall(page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue  # http(s): not ours to check offline
            file, _, anchor = target.partition("#")
            path = (page.parent / file).resolve() if file else page
            if not path.exists() or (anchor and path.suffix == ".md" and anchor not in anchors(path)):
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken


def test_the_space_installs_the_cpu_build_of_the_torch_the_app_pins():
    """A Space installs pre-requirements.txt first: torch's CPU build from PyTorch's index, the same version as
    requirements.txt pins (so that pin is met, and PyPI's CUDA build never comes)."""
    pinned = re.search(r"^torch==(\S+)$", (ROOT / "requirements.txt").read_text(), flags=re.M).group(1)
    first = (ROOT / "pre-requirements.txt").read_text().splitlines()
    lines = [line for line in first if line and not line.startswith("#")]
    assert lines == ["--extra-index-url https://download.pytorch.org/whl/cpu", f"torch=={pinned}+cpu"]
    assert "pre-requirements.txt" not in (ROOT / "requirements-dev.txt").read_text()  # CI never reads it


def test_the_deployment_section_names_the_settings_it_tells_you_to_set():
    from appkit import settings

    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Deploying it"):text.index("## Read on")]
    named = set(re.findall(r"`(WAREHOUSE_[A-Z_]+|GRADIO_[A-Z_]+)", section))
    assert {"WAREHOUSE_TRUST_FORWARDED_FOR", "WAREHOUSE_MAX_CACHE_BYTES"} <= named
    assert settings.TRUST_FORWARDED_FOR in (0, 1) and "pre-requirements.txt" in section
    source = (ROOT / "appkit" / "settings.py").read_text()
    assert all(name in source or name == "GRADIO_TEMP_DIR" for name in named)  # no setting it names is made up
