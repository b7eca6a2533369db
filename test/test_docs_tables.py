"""The docs print each node's parameter table as the code declares it (one owner: the table in
the core; the page is regenerated, never edited by hand)."""
from __future__ import annotations

import re

from atr_ros.core.detector_params import DETECTOR_PARAMS
from atr_ros.core.params import markdown_table
from test_detector_support import REPO


def test_detector_page_holds_the_detector_table():
    page = (REPO / "docs" / "detector.md").read_text()
    block = re.search(r"<!-- detector parameters: generated.*?-->\n(.*?)\n<!-- end detector parameters -->", page, re.S)
    assert block, "docs/detector.md lacks the generated parameter table"
    assert block.group(1) == markdown_table(DETECTOR_PARAMS), \
        "docs/detector.md's parameter table differs from DETECTOR_PARAMS: regenerate it with markdown_table"
