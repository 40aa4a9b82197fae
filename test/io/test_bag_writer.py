"""BagWriter.close_or_abort, the end of a recording cut short (the simulators' live
recorders): the bag finished and readable, or, when finishing fails, no partial output left."""

from __future__ import annotations

from rosbags.highlevel import AnyReader

from axbycz_calib.io.bag_writer import BagWriter


def _write(w: BagWriter, n: int = 20) -> None:
    for i in range(n):
        w.add("/tracker/marker_pose", 1_000_000_000 + 10_000_000 * i, "tracker", (0.1 * i, 0.0, 0.5),
              (0.0, 0.0, 0.0, 1.0))


def test_close_or_abort_keeps_what_was_written(tmp_path):
    path = tmp_path / "rec.mcap"
    w = BagWriter(path)
    _write(w)
    w.close_or_abort()
    with AnyReader([path]) as r:
        assert sum(1 for _ in r.messages()) == 20
    assert [p.name for p in tmp_path.iterdir()] == ["rec.mcap"]  # the temporary folder is gone


def test_close_or_abort_removes_the_partial_output_when_finishing_fails(tmp_path):
    path = tmp_path / "rec.mcap"
    w = BagWriter(path)
    _write(w)
    (path / "in_the_way").mkdir(parents=True)  # a folder now holds the bag's name: the move fails
    w.close_or_abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]
    assert [p.name for p in path.iterdir()] == ["in_the_way"]
