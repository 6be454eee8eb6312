"""The status file a real-time loop hands to its writer thread: the newest text lands, whole, and close()
leaves the last one on disk."""

import json

from gvhc.runtime.status_file import StatusFile


def test_the_newest_status_is_on_disk_after_close_and_never_half_written(tmp_path):
    path = tmp_path / "status.json"
    sf = StatusFile(path)
    for k in range(2000):
        sf.submit(json.dumps({"k": k, "pad": "x" * 200}))
        if path.exists():
            assert json.loads(path.read_text())["k"] <= k  # whatever a reader sees parses
    sf.close(json.dumps({"k": "final"}))
    assert json.loads(path.read_text()) == {"k": "final"} and sf.errors == 0
    assert not (tmp_path / "status.tmp").exists()


def test_a_failing_disk_is_counted_not_raised_into_the_loop(tmp_path):
    sf = StatusFile(tmp_path / "missing_dir" / "status.json")
    sf.submit("{}")
    sf.close()
    assert sf.errors >= 1
