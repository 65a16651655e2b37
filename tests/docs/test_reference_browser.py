"""The API reference page opened in a headless browser (Debian's chromium-headless-shell, which .ci/run installs):
its formulas are laid out as mathematics, every one of them MathML with a size, each fraction's numerator above
its denominator and each superscript raised above its base.

A probe script, added to a copy of the page beside it, writes the layout into the DOM that ``--dump-dom`` prints."""

from __future__ import annotations

import html
import json
import re
import subprocess
from pathlib import Path

PROBE = """<script>
const box = (e) => { const r = e.getBoundingClientRect(); return {top: r.top, bottom: r.bottom, width: r.width,
                                                                 height: r.height}; };
const layout = {
  math: [...document.querySelectorAll("math")].map((m) => ({namespace: m.namespaceURI, box: box(m)})),
  mfrac: [...document.querySelectorAll("mfrac")].map((f) => [box(f.children[0]), box(f.children[1])]),
  msup: [...document.querySelectorAll("msup")].map((s) => [box(s.children[0]), box(s.children[1])]),
};
const out = document.createElement("pre");
out.id = "layout-probe";
out.textContent = JSON.stringify(layout);
document.body.append(out);
</script>"""


def layout(browser: str, page: Path) -> dict:
    """The probe's findings on ``page`` (a copy with the probe is written beside it, so its links still work)."""
    probed = page.with_name("layout-probe.html")
    probed.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    run = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1280,1000", "--dump-dom",
         probed.as_uri()],
        capture_output=True, text=True, timeout=180,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    found = re.search(r'<pre id="layout-probe">(.*?)</pre>', run.stdout, re.S)
    assert found, f"the probe did not run: {run.stderr[-2000:]}"
    return json.loads(html.unescape(found[1]))


def check_typeset(found: dict) -> None:
    assert len(found["math"]) > 150 and len(found["mfrac"]) > 20 and len(found["msup"]) > 20
    assert {m["namespace"] for m in found["math"]} == {"http://www.w3.org/1998/Math/MathML"}
    assert [m for m in found["math"] if m["box"]["width"] <= 0 or m["box"]["height"] <= 0] == []
    assert [f for f in found["mfrac"] if f[0]["bottom"] > f[1]["top"] + 0.5] == []
    assert [s for s in found["msup"] if s[1]["bottom"] >= s[0]["bottom"]] == []


def test_the_reference_formulas_are_typeset(chromium, site):
    check_typeset(layout(chromium, site / "reference" / "index.html"))


def test_the_check_sees_formulas_left_as_text(chromium, site, tmp_path):
    """The same markup outside <math> is unknown HTML, laid out inline: numerator beside denominator."""
    untypeset = tmp_path / "index.html"
    untypeset.write_text(re.sub(r"<(/?)math\b", r"<\1span", (site / "reference" / "index.html").read_text()))
    found = layout(chromium, untypeset)
    assert found["math"] == []
    assert [f for f in found["mfrac"] if f[0]["bottom"] > f[1]["top"] + 0.5]
