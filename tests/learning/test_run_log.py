"""The run folder's episode log and checkpoint (ttdrake.learning.run_log): what a kill leaves."""

import numpy as np
import pytest
import torch

from ttdrake.learning.run_log import (
    RunLog,
    RunLogError,
    encode_record,
    read_log,
    resume_records,
    write_text_atomic,
)


def write_run(folder, episodes, checkpoint_after, identity=None):
    """A run folder with ``episodes`` records and checkpoints after the given episode counts."""
    with RunLog(folder) as log:
        log.start(resume=False, identity=identity)
        for i in range(episodes):
            log.append({"episode": i, "x": 0.1 * i, "v": [i, -i]})
            if i + 1 in checkpoint_after:
                log.checkpoint({"weights": torch.full((3,), float(i)), "n": i + 1}, i + 1)
    return RunLog(folder)


def test_records_round_trip_exactly_and_a_torn_last_line_is_dropped(tmp_path):
    values = [0.1, 1 / 3, np.pi, 1e-300, -0.0, float("inf")]
    write_run(tmp_path, 0, ())
    with RunLog(tmp_path) as log:
        log.start(resume=False)
        for i, v in enumerate(values):
            log.append({"episode": i, "x": v})
    path = tmp_path / "episodes.jsonl"
    records, ends, torn = read_log(path)
    assert [r["x"] for r in records] == values and not torn  # floats back to the bit
    assert ends[-1] == path.stat().st_size
    # A kill mid-write leaves part of a line: it is dropped, the others are kept.
    line = encode_record({"episode": 6, "x": 2.5})
    with open(path, "ab") as f:
        f.write(line[: len(line) // 2])
    records2, ends2, torn2 = read_log(path)
    assert torn2 and records2 == records and ends2 == ends
    # A whole line whose text is bad, at the end, is torn too; in the middle it is corruption.
    path.write_bytes(path.read_bytes()[: ends[-1]] + b'{"episode": 6, "x\n')
    assert read_log(path)[2] and len(read_log(path)[0]) == len(values)
    path.write_bytes(b'{"episode": 0}\n{bad\n{"episode": 2}\n')
    with pytest.raises(RunLogError, match="line 2"):
        read_log(path)


def test_resume_continues_from_the_checkpoint_and_cuts_the_lines_past_it(tmp_path):
    log = write_run(tmp_path, 7, checkpoint_after=(2, 5), identity={"seed": 3})
    path = tmp_path / "episodes.jsonl"
    with open(path, "ab") as f:  # the kill: a torn eighth line
        f.write(b'{"episode": 7, "x": 0.')
    # and a checkpoint write that never finished (the temporary file of os.replace)
    (tmp_path / "checkpoint.pt.tmp").write_bytes(b"half a checkpoint")
    point = log.start(resume=True, identity={"seed": 3})
    assert point.next_episode == 5 and point.dropped == 3  # lines 5, 6 and the torn one
    assert [r["episode"] for r in point.records] == [0, 1, 2, 3, 4]
    assert torch.equal(point.state["weights"], torch.full((3,), 4.0)) and point.state["n"] == 5
    # the file now ends with episode 4's line; the run goes on from there
    assert [r["episode"] for r in read_log(path)[0]] == [0, 1, 2, 3, 4]
    log.append({"episode": 5, "x": 0.5})
    log.checkpoint({"n": 6}, 6)
    log.close()
    records, _, torn = read_log(path)
    assert [r["episode"] for r in records] == [0, 1, 2, 3, 4, 5] and not torn
    assert RunLog(tmp_path).read_checkpoint()["state"] == {"n": 6}
    assert not (tmp_path / "checkpoint.pt.tmp").exists()  # replaced by the new checkpoint


def test_resume_without_a_checkpoint_starts_over_and_a_new_run_clears_the_folder(tmp_path):
    log = write_run(tmp_path, 2, checkpoint_after=())  # killed before its first checkpoint
    point = log.start(resume=True)
    log.close()
    assert point.next_episode == 0 and point.state is None and point.dropped == 2
    assert (tmp_path / "episodes.jsonl").read_bytes() == b""
    write_run(tmp_path, 3, checkpoint_after=(3,))
    fresh = RunLog(tmp_path)
    assert fresh.start(resume=False).next_episode == 0
    fresh.close()
    assert read_log(tmp_path / "episodes.jsonl")[0] == []
    assert fresh.read_checkpoint() is None


def test_a_resume_of_another_run_or_a_damaged_folder_is_refused(tmp_path):
    mine = {"seed": 3, "world": {"scenario": "serve", "noise": "none"}}
    log = write_run(tmp_path, 4, checkpoint_after=(4,), identity=mine)
    before = sorted((f.name, f.read_bytes()) for f in tmp_path.iterdir())
    other = {"seed": 4, "world": {"scenario": "serve", "noise": "robot"}}
    message = r"another run \(seed: 3 there, 4 now, world.noise: 'none' there, 'robot' now\)"
    with pytest.raises(RunLogError, match=message):
        log.check_resume(other)
    with pytest.raises(RunLogError, match=message):
        log.start(resume=True, identity=other)
    assert sorted((f.name, f.read_bytes()) for f in tmp_path.iterdir()) == before  # untouched
    assert log.check_resume({"world": {"noise": "none", "scenario": "serve"}, "seed": 3}) == 4
    # a log that lost lines the checkpoint counts
    path = tmp_path / "episodes.jsonl"
    _, ends, _ = read_log(path)
    path.write_bytes(path.read_bytes()[: ends[1]])
    with pytest.raises(RunLogError, match="holds 2 episodes but the checkpoint is after 4"):
        RunLog(tmp_path).start(resume=True, identity=mine)
    write_text_atomic(tmp_path / "checkpoint.pt", "not a checkpoint")
    with pytest.raises(RunLogError, match="not a readable checkpoint"):
        RunLog(tmp_path).read_checkpoint()
    torch.save({"format": "something else"}, tmp_path / "checkpoint.pt")
    with pytest.raises(RunLogError, match="not a run checkpoint"):
        RunLog(tmp_path).read_checkpoint()


def test_a_checkpoint_cannot_run_ahead_of_the_log(tmp_path):
    with RunLog(tmp_path) as log:
        log.start(resume=False)
        log.append({"episode": 0})
        with pytest.raises(ValueError, match="the log holds 1"):
            log.checkpoint({}, next_episode=2)
        with pytest.raises(TypeError):  # not JSON: nothing is written
            log.append({"episode": 1, "bad": object()})
        log.append({"episode": 1, "text": "a\nb"})  # a newline in a string stays in its line
    records, _, torn = read_log(tmp_path / "episodes.jsonl")
    assert records == [{"episode": 0}, {"episode": 1, "text": "a\nb"}] and not torn


def test_resume_records_cuts_a_torn_last_line_so_appends_stay_readable(tmp_path):
    path = tmp_path / "runs.jsonl"
    path.write_bytes(encode_record({"run": 1}) + encode_record({"run": 2}) + b'{"run": 3, "lo')
    assert resume_records(path) == [{"run": 1}, {"run": 2}]
    with open(path, "ab") as handle:  # the next run appended, as the benchmarks do
        handle.write(encode_record({"run": 3}))
    assert resume_records(path) == [{"run": 1}, {"run": 2}, {"run": 3}]
    assert resume_records(tmp_path / "absent.jsonl") == []
