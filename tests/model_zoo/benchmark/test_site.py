"""The leaderboard page as HTML, read without JavaScript (html.parser), and its files."""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import re
import shlex
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml

from model_zoo.benchmark import Confusion, SubmissionError, write_leaderboard_site
from model_zoo.cli import main


class Page(HTMLParser):
    """Tables (id → header cells and body rows), start tags, script and style text."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.tables: dict[str, dict] = {}
        self.scripts: list[str] = []
        self.styles: list[str] = []
        self._table: dict | None = None
        self._cell: dict | None = None
        self._row: dict | None = None
        self._in_head = False
        self._raw: list[str] | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag in ("script", "style"):
            self._raw = []
        elif tag == "table":
            self._table = {"attrs": a, "head": [], "rows": []}
            self.tables[a["id"]] = self._table
        elif tag == "thead":
            self._in_head = True
        elif tag == "tbody":
            self._in_head = False
        elif tag == "tr" and self._table is not None and not self._in_head:
            self._row = {"attrs": a, "cells": []}
            self._table["rows"].append(self._row)
        elif tag in ("td", "th") and self._table is not None:
            self._cell = {"tag": tag, "attrs": a, "text": "", "inner": [], "links": []}
            if self._in_head:
                self._table["head"].append(self._cell)
            elif self._row is not None:
                self._row["cells"].append(self._cell)
        elif self._cell is not None:
            self._cell["inner"].append(tag)
            if tag == "a":
                self._cell["links"].append(a["href"])

    def handle_endtag(self, tag):
        if tag in ("script", "style") and self._raw is not None:
            (self.scripts if tag == "script" else self.styles).append("".join(self._raw))
            self._raw = None
        elif tag in ("td", "th"):
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._raw is not None:
            self._raw.append(data)
        elif self._cell is not None:
            self._cell["text"] += data


@pytest.fixture(scope="module")
def site(site_results, tmp_path_factory):
    out = tmp_path_factory.mktemp("page") / "site"
    index = write_leaderboard_site(site_results["paths"], out)
    results = [json.loads(Path(p).read_text()) for p in site_results["paths"]]
    return index, Page(index.read_text(encoding="utf-8")), results


def _cells(row) -> dict[str, dict]:
    return {c["attrs"]["data-col"]: c for c in row["cells"]}


def _result_rows(table) -> dict[str, dict]:
    return {
        r["attrs"]["data-key"]: r for r in table["rows"] if r["attrs"]["data-source"] == "result"
    }


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


def test_tables_are_complete_without_javascript(site):
    _, page, results = site
    table3 = page.tables["table3"]
    rows = _result_rows(table3)
    assert len(rows) == len(results) == 3
    for i, r in enumerate(results):
        cells = _cells(rows[f"r{i}"])
        assert cells["model"]["tag"] == "th"
        assert cells["model"]["attrs"]["scope"] == "row"
        assert cells["model"]["text"] == r["submission"]["name"]
        for m in ("accuracy", "iou", "f1"):
            assert cells[m]["text"] == _pct(r["overall"][m])
        fps = r["speed"]["fps"] if r["speed"] else None
        assert cells["fps"]["text"] == ("-" if fps is None else f"{fps:.2f}")
    # every level of the results is there, each with every result's numbers
    levels = ["low", "medium", "high", "overall"]
    assert [t for t in page.tables if t.startswith("table4-")] == [f"table4-{lv}" for lv in levels]
    for lv in levels:
        rows = _result_rows(page.tables[f"table4-{lv}"])
        for i, r in enumerate(results):
            entry = r["overall"] if lv == "overall" else r["by_illumination"][lv]
            cells = _cells(rows[f"r{i}"])
            for m in ("accuracy", "precision", "recall", "iou", "f1"):
                assert cells[m]["text"] == _pct(entry[m]), (lv, i, m)
                assert float(cells[m]["attrs"]["data-value"]) == pytest.approx(100 * entry[m])
            assert cells["frames"]["text"] == str(entry["frames"])
    # first rendering sorted by IoU, best first, as the header says
    overall = page.tables["table4-overall"]
    heads = {h["attrs"].get("data-col"): h for h in overall["head"]}
    assert heads["iou"]["attrs"]["aria-sort"] == "descending"
    shown = [float(_cells(r)["iou"]["attrs"]["data-value"]) for r in overall["rows"]]
    assert shown == sorted(shown, reverse=True)


def test_headers_are_buttons_with_scope(site):
    _, page, _ = site
    for table in page.tables.values():
        for th in table["head"]:
            assert th["tag"] == "th"
            assert th["attrs"]["scope"] == "col"
            if th["text"] != "Files":
                assert th["inner"] == ["button"]


def test_best_bold_second_underlined_among_results(site):
    _, page, results = site
    ious = [r["overall"]["iou"] for r in results]
    best, second = (ious.index(x) for x in sorted(ious, reverse=True)[:2])
    assert len({round(x, 4) for x in ious}) == 3  # the fixtures differ
    rows = _result_rows(page.tables["table3"])
    marks = {k: _cells(r)["iou"] for k, r in rows.items()}
    assert marks[f"r{best}"]["inner"] == ["strong"]
    assert marks[f"r{second}"]["inner"] == ["u"]
    third = ({0, 1, 2} - {best, second}).pop()
    assert marks[f"r{third}"]["inner"] == []
    # the paper's rows are shown, marked as the paper's, and never bold
    paper = [r for r in page.tables["table3"]["rows"] if r["attrs"]["data-source"] == "paper"]
    names = {_cells(r)["model"]["text"].replace(" paper", "") for r in paper}
    assert names == {"dmf_mixed_rgb_rgdd", "offnet_rgb_dd"}
    for r in paper:
        assert "span" in _cells(r)["model"]["inner"]  # the badge
        assert all(c["inner"] in ([], ["a"]) for c in r["cells"] if c["tag"] == "td")
        if _cells(r)["model"]["text"].startswith("dmf_mixed"):
            assert _cells(r)["iou"]["text"] == "89.16"
            assert _cells(r)["fps"]["text"] == "25.58"
    low_paper = [
        r for r in page.tables["table4-low"]["rows"] if r["attrs"]["data-source"] == "paper"
    ]
    assert len(low_paper) == 7  # Table IV (a) has seven rows


def test_user_text_is_escaped(site, site_results):
    index, page, _ = site
    text = index.read_text(encoding="utf-8")
    # the name appears as text, never as markup
    names = [_cells(r)["model"]["text"] for r in _result_rows(page.tables["table3"]).values()]
    assert site_results["evil_name"] in names
    assert [t for t, _ in page.tags].count("script") == 1
    assert "img" not in [t for t, _ in page.tags]
    assert "<script>alert" not in text
    # nothing is loaded from anywhere: no src, stylesheets or scripts from outside
    for tag, attrs in page.tags:
        assert "src" not in attrs, tag
        if tag == "link":
            assert attrs["href"] == "data:,"
    # the CSP allows exactly the inline script and style (by hash) and no network
    csp = next(
        a["content"] for t, a in page.tags if a.get("http-equiv") == "Content-Security-Policy"
    )
    for body in (page.scripts[0], page.styles[0]):
        digest = base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()
        assert f"'sha256-{digest}'" in csp
    assert csp.startswith("default-src 'none';")


def test_rows_link_their_files(site, site_results):
    index, page, _ = site
    root = index.parent
    rows = _result_rows(page.tables["table3"])
    for n, source in enumerate(site_results["paths"]):
        links = _cells(rows[f"r{n}"])["links"]["links"]
        assert links[0].startswith(f"results/{n:02d}-")
        assert (root / links[0]).read_bytes() == Path(source).read_bytes()
        # the model has a card (local weights folder), the predictions do not
        assert len(links) == (2 if n == 0 else 1)
    # the model's card is copied beside the page and linked
    card = root / "cards" / "00-dmf_mixed_rgb_rgdd" / "README.md"
    assert card.read_text() == (site_results["weights"] / "README.md").read_text()
    assert _cells(rows["r0"])["links"]["links"][1] == "cards/00-dmf_mixed_rgb_rgdd/README.md"
    # a Space's front matter
    readme = (root / "README.md").read_text()
    front = yaml.safe_load(readme.split("---\n")[1])
    assert front["sdk"] == "static"
    assert front["app_file"] == "index.html"
    assert front["title"] == "TOMD leaderboard"


def test_plot_has_one_mark_per_frame(site):
    _, page, results = site
    marks = [a for t, a in page.tags if t == "circle" and a.get("class") == "mark"]
    for i, r in enumerate(results):
        want = sorted(
            (f["lux"], 100 * Confusion.from_dict(f["confusion"]).iou)
            for f in r["frames"]
            if f["lux"] is not None and not math.isnan(Confusion.from_dict(f["confusion"]).iou)
        )
        got = sorted(
            (float(a["data-lux"]), float(a["data-iou"]))
            for a in marks
            if a["data-result"] == f"r{i}"
        )
        assert len(got) == len(r["frames"]) == 9
        assert got == want  # data-* carry repr(): exact
    bars = [a for t, a in page.tags if t == "rect" and a.get("class") == "bar"]
    assert len(bars) == 3 * 4
    for a in bars:
        r = results[int(a["data-result"][1:])]
        lv = a["data-level"]
        entry = r["overall"] if lv == "overall" else r["by_illumination"][lv]
        assert float(a["data-value"]) == pytest.approx(100 * entry["iou"])


def test_metric_dataset_and_how_to_submit(site, site_results, tiny_repo, tmp_path, monkeypatch):
    index, _, results = site
    text = index.read_text(encoding="utf-8")
    ds = results[0]["dataset"]
    assert ds["data_sha256"] in text
    assert "tomd-pooled-traversable" in text
    assert "version 1.0" in text
    # the page's commands are the real ones: run them as printed
    import html

    commands = [html.unescape(c) for c in re.findall(r"<pre><code>(tomd [^<]+)</code></pre>", text)]
    predictions = next(c for c in commands if "--predictions" in c)
    board = next(c for c in commands if c.startswith("tomd leaderboard"))
    assert predictions.startswith(f"tomd evaluate {shlex.quote(str(tiny_repo))} --config annotated")
    monkeypatch.chdir(tmp_path)
    os.symlink(site_results["predictions"], tmp_path / "my_predictions")
    assert main([*shlex.split(predictions)[1:], "--quiet"]) == 0
    scored = json.loads((tmp_path / "results" / "my_method.json").read_text())
    assert scored["submission"]["name"] == "my method"
    assert scored["overall"] == results[1]["overall"]  # the same masks as "flipped-rows"
    argv = shlex.split(board.replace("results/*.json", "results/my_method.json"))[1:]
    assert main(argv) == 0
    assert (tmp_path / "site" / "index.html").is_file()


def test_cli_html(site_results, tmp_path, capsys):
    out = tmp_path / "web"
    paths = [str(p) for p in site_results["paths"]]
    assert main(["leaderboard", *paths, "--html", str(out), "--title", "A & B"]) == 0
    assert f"wrote {out / 'index.html'}" in capsys.readouterr().out
    assert "<title>A &amp; B</title>" in (out / "index.html").read_text()
    assert sorted(p.name for p in (out / "results").iterdir()) == [
        "00-dmf_mixed_rgb_rgdd.json",
        "01-flipped-rows.json",
        "02-img_src_x_onerror_alert_1_quoted_td_table_script_alert_2_script.json",
    ]


def test_rebuild_from_the_copies(site_results, tmp_path):
    out = tmp_path / "s"
    write_leaderboard_site(site_results["paths"], out)
    copies = sorted((out / "results").iterdir())
    before = [p.read_bytes() for p in copies]
    index = write_leaderboard_site(copies, out)  # the inputs are the files it rewrites
    assert [p.read_bytes() for p in sorted((out / "results").iterdir())] == before
    assert "flipped-rows" in index.read_text()
    with pytest.raises(SubmissionError, match="no results"):
        write_leaderboard_site([], out)


def _prose(html: str) -> str:
    """The page's text, tags dropped and white space collapsed."""
    return " ".join(re.sub(r"<[^>]+>", " ", html).split())


def test_fps_and_the_masks_filter_are_said_in_words(site, site_results, tmp_path):
    index, _, results = site
    text = _prose(index.read_text(encoding="utf-8"))
    device = results[0]["speed"]["device"]
    assert (
        f"FPS was measured on {device}; FPS from different machines cannot be compared. "
        "Results submitted as masks have no FPS."
    ) in text
    assert "unknown (results submitted as masks)" in text
    assert "predictions folders" not in text
    assert "no device" not in text
    # only the two mask submissions: no device at all
    masks_only = write_leaderboard_site(site_results["paths"][1:], tmp_path / "masks")
    text = _prose(masks_only.read_text(encoding="utf-8"))
    assert "No FPS here: every result was submitted as masks, not as a model to time." in text
    assert "FPS was measured" not in text


def test_dataset_text_is_escaped_in_commands_and_lists(site):
    """The template escapes every value, the dataset's too (a repository is a user's path)."""
    import copy
    import html

    from model_zoo.benchmark.site import render_site

    _, _, results = site
    evil = "<b>my \"lab\" & 'co'</b>"
    edited = copy.deepcopy(results)
    for r in edited:
        r["dataset"]["repository"] = evil
    text = render_site(edited, paper_rows=False)
    page = Page(text)
    assert "b" not in [t for t, _ in page.tags]
    commands = [html.unescape(c) for c in re.findall(r"<pre><code>(tomd [^<]+)</code></pre>", text)]
    assert commands
    for command in commands:
        assert shlex.quote(evil) in command
    shown = [html.unescape(d) for d in re.findall(r"<dd>([^<]*)</dd>", text)]
    assert evil in shown  # the dataset list, as text
