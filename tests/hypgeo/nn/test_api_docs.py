"""Every python snippet of docs/api.md runs and its assertions hold."""

import re
from pathlib import Path

import pytest

API = Path(__file__).resolve().parents[3] / "docs" / "api.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", API.read_text(), flags=re.S)


def test_doc_has_snippets_for_every_public_layer():
    import hypgeo.nn

    text = API.read_text()
    for name in hypgeo.nn.__all__:
        assert f"`{name}" in text, name
    assert len(SNIPPETS) >= 8


@pytest.mark.parametrize("code", SNIPPETS, ids=[f"snippet{i}" for i in range(len(SNIPPETS))])
def test_snippet_runs(code):
    import torch

    # a snippet that draws from torch's global generator sees the same numbers whatever ran before it in the
    # process (its assertions are checked for these draws)
    torch.manual_seed(0)
    exec(compile(code, str(API), "exec"), {})
