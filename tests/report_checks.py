"""Checks of the report folders: the numbers a page shows are the result JSON's, its images decode.

Imported by the report tests under this name (``tests`` is on ``sys.path`` through its
conftest). The N-wire page (``uscal.calib.nwire.report.write_report``) is parsed with the standard
library's ``html.parser``; its numbers are compared with the ``uscal.nwire/1`` result at the
precision the page prints them (half a unit of the last printed digit).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np

__all__ = ["ReportPage", "assert_figure", "assert_nwire_page", "parse_page"]

_NUMBER = r"[-+]?\d+(?:\.\d+)?"


@dataclass
class ReportPage:
    """What an HTML report shows: table rows (cell texts), ``<pre>`` blocks, images, text."""

    rows: list[list[str]] = field(default_factory=list)
    pre: list[str] = field(default_factory=list)
    images: list[str] = field(default_factory=list)
    text: str = ""


class _Parser(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.page = ReportPage()
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._pre: list[str] | None = None
        self._text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "pre":
            self._pre = []
        elif tag == "img":
            self.page.images.append(dict(attrs)["src"] or "")

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.page.rows.append(self._row)
            self._row = None
        elif tag == "pre" and self._pre is not None:
            self.page.pre.append("".join(self._pre))
            self._pre = None

    def handle_data(self, data: str) -> None:
        for sink in (self._cell, self._pre):
            if sink is not None:
                sink.append(data)
        self._text.append(data)

    def close(self) -> None:
        super().close()
        self.page.text = " ".join("".join(self._text).split())


def parse_page(path: Path) -> ReportPage:
    """Parse an HTML report page."""
    parser = _Parser()
    parser.feed(path.read_text(encoding="utf-8"))
    parser.close()
    return parser.page


def assert_figure(path: Path) -> None:
    """``path`` is a PNG that decodes to a non-empty image that is not one flat colour."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"{path}: does not decode"
    assert image.shape[0] > 50 and image.shape[1] > 50, (path, image.shape)
    assert float(np.ptp(image)) > 0, f"{path}: a blank image"


def _close(shown: str, value: float, decimals: int) -> bool:
    return abs(float(shown) - value) <= 0.5 * 10.0**-decimals + 1e-12 * max(1.0, abs(value))


def _assert_metrics_row(cells: list[str], d: dict) -> None:
    """One row of the figures table against a ``calibration``/``validation`` block."""
    pre, r2 = d["pre3d_mm"], d["reprojection2d_mm"]
    assert cells[1] == f"{d['segmented']}/{d['frames']}" and cells[2] == str(d["used"]), cells
    expected = [r2["rms"], d["reprojection2d_px"]["rms"], r2["common_shift_rms"], r2["rest_rms"]]
    mean, sd = cells[7].split("±")
    shown = [*cells[3:7], mean, sd, *cells[8:11]]
    expected += [pre["mean"], pre["std"], pre["mean_untrimmed"], pre["along_wire_rms"],
                 pre["across_wire_rms"]]
    for text, value in zip(shown, expected, strict=True):
        if value is None:
            assert text.strip() == "-", (cells, expected)
        else:
            assert _close(text, value, 3), (cells, expected)


def assert_nwire_page(folder: Path, result: dict) -> ReportPage:
    """``folder/index.html`` shows the numbers of ``result`` (a ``uscal.nwire/1`` dict).

    Checks the method, spacing, lag, the ImageToProbe matrix, every row of the figures
    table, the cross-validation sentence, and that every ``<img>`` exists and decodes and
    every PNG of the folder is on the page.
    """
    page = parse_page(folder / "index.html")
    method = re.search(r"Method (\S+); spacing (" + _NUMBER + r") x (" + _NUMBER + r") mm/px; "
                       r"tracker lag (" + _NUMBER + r") ms", page.text)
    assert method is not None, page.text[:300]
    assert method[1] == result["method"]
    for shown, value in zip(method.groups()[1:3], result["spacing_mm_per_px"], strict=True):
        assert _close(shown, value, 5), (shown, value)
    assert _close(method[4], 1e3 * (result["tracker_lag_s"] or 0.0), 1)
    matrix = np.array(page.pre[0].split(), dtype=float).reshape(4, 4)
    np.testing.assert_allclose(matrix, result["ImageToProbe"], rtol=0, atol=5e-7 + 1e-12)
    header, *rows = page.rows
    assert header[0] == "set" and len(header) == 11, header
    labels = [r[0] for r in rows]
    used = dict(result["calibration"]) | result["calibration"]["used_frames"]
    blocks = {"calibration (all segmented)": result["calibration"],
              "calibration (used frames)": used}
    if result.get("validation") is not None:
        blocks["validation"] = result["validation"]
    assert labels == list(blocks), labels
    for cells in rows:
        assert len(cells) == 11, cells
        _assert_metrics_row(cells, blocks[cells[0]])
    cv = result.get("cross_validation")
    found = re.search(r"Cross-validation over (\d+) contiguous time blocks \(held out\): 2D RMS ("
                      + _NUMBER + r") mm, PRE3D (" + _NUMBER + r") ± (" + _NUMBER + r") mm",
                      page.text)
    assert (found is None) == (cv is None), (cv, page.text[:300])
    if cv is not None:
        assert int(found[1]) == cv["blocks"]
        for shown, value in zip(found.groups()[1:],
                                (cv["reprojection2d_mm"]["rms"], cv["pre3d_mm"]["mean"],
                                 cv["pre3d_mm"]["std"]), strict=True):
            assert _close(shown, value, 3), (shown, value)
    assert page.images and len(set(page.images)) == len(page.images), page.images
    for src in page.images:
        assert "/" not in src and (folder / src).is_file(), src
        assert_figure(folder / src)
    assert sorted(p.name for p in folder.glob("*.png")) == sorted(page.images)
    return page
