"""The measured table of docs/model.md is the one tools/model_table.py makes from perf/."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("model_table", ROOT / "tools/model_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_table_matches_the_stored_results():
    tool = _tool()
    page = (ROOT / "docs" / "model.md").read_text()
    assert tool.replaced(page, tool.render()) == page


def test_the_table_follows_the_json(tmp_path):
    """A changed number in the stored results changes the table (it is not typed by hand)."""
    tool = _tool()
    for name in tool.SOURCES:
        (tmp_path / f"model-{name}.json").write_text(
            (ROOT / "perf" / f"model-{name}.json").read_text()
        )
    before = tool.render(tmp_path)
    path = tmp_path / "model-icub-grasp.json"
    result = json.loads(path.read_text())
    result["fused"]["auroc"] = 0.1234
    path.write_text(json.dumps(result))
    after = tool.render(tmp_path)
    assert "0.123" in after and after != before
