"""docs/results.md is generated from benchmarks/results/*.json (`make results`): regenerating it must
give the committed file, so the document never drifts from the measurements."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _make_results():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "benchmarks" / "make_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_results_doc_matches_the_result_jsons(tmp_path):
    out = tmp_path / "results.md"
    out.write_text(_make_results().render_doc())
    committed = (ROOT / "docs" / "results.md").read_text()
    assert out.read_text() == committed, "docs/results.md is stale: run `make results` and commit it"


def test_every_result_json_records_its_provenance():
    import json

    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        data = json.loads(path.read_text())
        # sim.json and compare.json hold one independently measured entry per scenario
        records = list(data.values()) if path.name in ("sim.json", "compare.json") else [data]
        for record in records:
            # benchmarks/provenance.py's fields, under "provenance" or spread into the record itself
            p = record.get("provenance", record)
            assert p["commit"] and p["date"] and isinstance(p["machine"], dict), path.name


def test_readme_summary_table_matches_the_result_json():
    readme = (ROOT / "README.md").read_text()
    assert _make_results().with_summary(readme) == readme, "README.md's summary table is stale: run `make results` and commit it"
