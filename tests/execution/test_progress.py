"""Progress lines: the jobs done, those left, and a time to go from the time spent on the jobs done."""

from __future__ import annotations

from pipeline.execution.progress import Countdown, duration


def test_durations_read_as_a_person_writes_them():
    assert [duration(s) for s in (0.4, 42, 185, 4320, -1)] == ["0 s", "42 s", "3 min 5 s", "1 h 12 min", "0 s"]


def test_the_time_to_go_weighs_each_job_by_its_expected_seconds():
    now = [0.0]
    lines: list[str] = []
    countdown = Countdown(lines.append, "finger: seed runs", [10.0, 30.0, 60.0], clock=lambda: now[0])
    now[0] = 40.0  # the 30 s job took 40 s: the 70 s left take 40 * 70 / 30
    countdown(1)
    assert lines == ["finger: seed runs: 1/3 done, 2 left, about 1 min 33 s to go"]
    now[0] = 50.0
    countdown(0)
    now[0] = 120.0
    countdown(2)
    assert lines[-1] == "finger: seed runs: 3/3 done"


def test_unknown_lengths_count_alike_and_runs_already_there_take_no_time():
    now = [0.0]
    lines: list[str] = []
    countdown = Countdown(lines.append, "search runs", [0.0, 0.0, 0.0, 0.0], already=[True, False, False, False],
                          clock=lambda: now[0])
    countdown(0)  # resumed: found finished, reported at the start's count, not timed
    assert lines == []
    now[0] = 10.0
    countdown(2)
    assert lines == ["search runs: 2/4 done, 2 left, about 20 s to go"]


def test_a_stage_that_runs_over_a_minute_ends_with_its_wall_time_and_the_machine(monkeypatch, capsys):
    from pipeline.cli import main as cli
    from pipeline.records.run import Machine

    assert cli.main(["models"]) == 0
    assert "models:" not in capsys.readouterr().err  # a quick stage says nothing more
    monkeypatch.setattr(cli, "WALL_TIME_AFTER_S", 0.0)
    assert cli.main(["models"]) == 0
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("tendon-finger models: ") and line.endswith(f" on {Machine.here().describe()}")
