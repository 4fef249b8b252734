"""Smoke tests: every scenario script's build() runs tiny."""

import json

import verify_cantilever


def test_verify_cantilever_main_writes_results(tmp_path):
    result = verify_cantilever.main(["--out", str(tmp_path), "--sizes", "2", "3", "--no-init"])
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["rows"][1]["error"] < saved["rows"][0]["error"]
    assert (tmp_path / "cantilever.vtu").stat().st_size > 0
    assert result["rate"] > 0
