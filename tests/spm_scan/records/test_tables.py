"""A planner's tables on the event data path (spm_scan.engine.events, "Tables"): rows appended
or rewritten by events, the same in memory (MemorySink) and in the record (ScanWriter), each
event committed at once (a reader in another process sees it while the writer is open)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.engine.events import ROWS_KEY, EventGroups, MemorySink, table_rows
from spm_scan.records.scan import read_scan
from tests.spm_scan.records.test_recording import make_writer, rows, run_python

TABLES = {
    "finds": (("x_nm", "f"), ("climbs", "i"), ("kind", "s8")),
    "more/steps": (("t_s", "f"),),
}


def test_an_event_appends_rows_and_fills_what_it_leaves_out() -> None:
    where, v = table_rows("finds", TABLES["finds"], {"x_nm": [1.0, 2.0], "kind": "ab"}, 0)
    assert where is None
    assert v["x_nm"].tolist() == [1.0, 2.0] and v["climbs"].tolist() == [-1, -1]
    assert v["kind"].tolist() == ["ab", "ab"]  # a scalar is every row's
    where, v = table_rows("finds", TABLES["finds"], {ROWS_KEY: [1], "climbs": 3}, 2)
    assert where.tolist() == [1] and v == {"climbs": v["climbs"]} and v["climbs"][0] == 3
    one = table_rows("finds", TABLES["finds"], {"x_nm": math.nan}, 0)[1]
    assert math.isnan(one["x_nm"][0])


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"y_nm": 1.0}, "no column 'y_nm'"),
        ({"x_nm": [1.0, 2.0], "climbs": [1, 2, 3]}, "different shapes"),
        ({"x_nm": [[1.0]]}, "different shapes"),
        ({ROWS_KEY: 2, "climbs": 1}, "rows [2] not among its 2"),
    ],
)
def test_a_bad_table_event_is_refused_by_name(doc: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        table_rows("finds", TABLES["finds"], doc, 2)


def _events() -> list[tuple[str, dict]]:
    return [
        ("finds", {"x_nm": 1.5, "climbs": 1, "kind": "climb"}),
        ("more/steps", {"t_s": [0.1, 0.2, 0.3]}),
        ("finds", {"x_nm": 2.5, "climbs": 1, "kind": "relock"}),
        ("finds", {ROWS_KEY: 0, "climbs": 2}),
        ("finds", {ROWS_KEY: [0, 1], "x_nm": [1.25, 2.25]}),
        ("summary", {"n": 2}),
    ]


def test_memory_and_the_record_hold_the_same_tables(tmp_path: Path) -> None:
    mem = MemorySink()
    path = tmp_path / "t.h5"
    with make_writer(path, tables=TABLES) as w:
        for sink in (mem, w):
            sink.start({"planner": {"planner": "test"}, "tables": TABLES})
        w.append(rows(0, 3))
        for name, doc in _events():
            mem.event(name, doc)
            w.event(name, doc)
    rec = read_scan(path)
    finds = rec.extras["finds"]
    assert finds["n_rows"] == 2 and finds["x_nm"].tolist() == [1.25, 2.25]
    assert finds["climbs"].tolist() == [2, 1] and list(finds["kind"]) == ["climb", "relock"]
    assert rec.extras["more"]["steps"]["t_s"].tolist() == [0.1, 0.2, 0.3]
    assert rec.extras["summary"] == {"n": 2}
    m = mem.groups["finds"]
    assert m["x_nm"].tolist() == [1.25, 2.25] and m["climbs"].tolist() == [2, 1]
    assert list(m["kind"]) == ["climb", "relock"]


READER = """
import json, sys
from spm_scan.records.scan import read_scan
r = read_scan(sys.argv[1])
t = r.extras.get("finds", {})
print(json.dumps({"n": r.n_committed, "x": [float(v) for v in t.get("x_nm", [])],
                  "status": r.exit_status}))
"""


def test_a_table_event_is_on_disk_at_once_with_the_rows_before_it(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    w = make_writer(path, tables=TABLES, flush_interval_s=3600.0)
    w.start({"tables": TABLES})
    w.append(rows(0, 10))  # buffered (an hour's flush interval)
    w.event("finds", {"x_nm": 7.0, "climbs": 1, "kind": "climb"})
    live = json.loads(run_python(READER, str(path)).stdout)
    assert live == {"n": 10, "x": [7.0], "status": None}  # the row, and the samples before it
    w.close("success")
    assert json.loads(run_python(READER, str(path)).stdout)["status"] == "success"


def test_a_planner_table_the_layout_lacks_is_refused_before_any_row(tmp_path: Path) -> None:
    with make_writer(tmp_path / "a.h5", tables={"finds": TABLES["finds"]}) as w:
        with pytest.raises(ConfigError, match="'more/steps', which the record's layout"):
            w.start({"tables": TABLES})
        w.start({"tables": {"finds": TABLES["finds"]}})
    for bad in ("samples", "lock/x", "reason"):
        with pytest.raises(ConfigError, match="one of the record's own names"):
            make_writer(tmp_path / f"{bad.replace('/', '-')}.h5", tables={bad: (("x_nm", "f"),)})


def test_event_groups_fold_a_table_only_once_declared() -> None:
    g = EventGroups()
    g.add("finds", {"x_nm": 1.0})  # not declared: an ordinary group
    assert g.groups["finds"] == {"x_nm": 1.0}
    g = EventGroups()
    g.declare(TABLES)
    g.add("finds", {"x_nm": 1.0})
    g.add("finds", {"x_nm": 2.0})
    assert np.asarray(g.groups["finds"]["x_nm"]).tolist() == [1.0, 2.0]
