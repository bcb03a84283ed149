"""Names from run files and layouts cannot break the HTML replay page (end its script, open a
comment or a script, inject markup): the page still holds the whole episode."""

import dataclasses
import html
import json
import re

import pytest

from agvmarl.experiments import replay, sources

HOSTILE = [
    "<!--<script>",
    "</script>",
    "</SCRIPT ><script>alert(1)</script>",
    "<!-- -->",
    "a & b &amp; <b>c</b>",
    "</title><h1>x</h1>",
    "__DATA__ __TITLE__",
]


@pytest.fixture(scope="module")
def recorded():
    return replay.record(sources.from_random("small", seed=0), seed=2, steps=6)


def script_text(page: str, element_id: str) -> str:
    """The text of a script element as an HTML parser reads it: up to the first ``</script``
    in any case (SPEC of HTML: script data ends there, unless ``<!--`` opened an escape)."""
    start = page.index(f'<script type="application/json" id="{element_id}">')
    start = page.index(">", start) + 1
    end = re.compile("</script", re.I).search(page, start)
    assert end is not None
    return page[start : end.start()]


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_names_leave_the_page_whole(recorded, name):
    rec = dataclasses.replace(
        recorded, label=name, layout=dataclasses.replace(recorded.layout, name=name)
    )
    page = replay.html_page(rec)
    text = script_text(page, "replay-data")
    # Nothing in the data can end the element early or switch the parser into an escape.
    assert "<" not in text and ">" not in text and "&" not in text
    data = json.loads(text)
    assert data == json.loads(json.dumps(replay.compact(rec)))
    assert data["label"] == name and data["layout_name"] == name
    assert len(data["frames"]) == len(rec.frames)
    # The page keeps its own two script elements and nothing else opens one.
    assert len(re.findall("<script", page, re.I)) == 2
    assert page.rstrip().endswith("</html>")
    # The title is text: escaped, and it reads back as the label.
    title = re.search("<title>(.*?)</title>", page, re.S).group(1)
    assert "<" not in title and html.unescape(title) == f"agvmarl replay: {name}"


def test_ordinary_names_are_unchanged(recorded):
    page = replay.html_page(recorded)
    assert f"<title>agvmarl replay: {recorded.label}</title>" in page
    assert json.loads(script_text(page, "replay-data")) == json.loads(
        json.dumps(replay.compact(recorded))
    )


def test_script_json_keeps_every_character():
    value = {"k<>&": ["</script>", "<!--", "\u2028", "é", "\\u003c"]}
    text = replay.script_json(value)
    assert not set("<>&") & set(text)
    assert json.loads(text) == value
