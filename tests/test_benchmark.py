"""rbpf.benchmark's report handling: a partial run (``--memory-only`` / ``--no-memory``) replaces only what it
measured."""

import json

import pytest

from rbpf.benchmark import merge_report


def test_partial_run_keeps_the_other_figures(tmp_path):
    out = tmp_path / "filter.json"
    out.write_text(json.dumps({"results": [{"fps": 3.1}], "blur": [{"distributions": 100}], "memory": {"a": 1}}))
    memory_only = merge_report({"results": [], "blur": [], "memory": {"a": 2}}, out, keep=("results", "blur"))
    assert memory_only == {"results": [{"fps": 3.1}], "blur": [{"distributions": 100}], "memory": {"a": 2}}
    timing_only = merge_report({"results": [{"fps": 4.0}], "memory": {}}, out, keep=("memory",))
    assert timing_only == {"results": [{"fps": 4.0}], "memory": {"a": 1}}
    # nothing to keep from, or nothing asked: the new report as it is
    assert merge_report({"results": []}, tmp_path / "absent.json", keep=("results",)) == {"results": []}
    assert merge_report({"results": []}, out, keep=()) == {"results": []}


def test_unreadable_report_is_a_clear_error(tmp_path):
    out = tmp_path / "filter.json"
    out.write_text("{not json")
    with pytest.raises(SystemExit, match="filter.json: cannot read the report to update"):
        merge_report({}, out, keep=("memory",))
