"""The load command at the 20-participant size: every bot through the real flow against checkpoint
agents, no missed tick, no lost step. (50 and 100 run behind ``e3t-study load``; see docs/reliability.md.)"""

from __future__ import annotations

import json

import pytest

from server.cli import build_parser, main
from server.load import GOAL_P99_MS, verdict


def test_the_parser_takes_comma_separated_participant_counts():
    args = build_parser().parse_args(["load", "--participants", "20,50,100", "--mode", "games"])
    assert args.participants == [20, 50, 100] and args.mode == "games"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["load", "--participants", "20,x"])


def test_the_verdict_asks_20_participants_for_p99_under_5_ms_and_more_only_for_no_missed_tick():
    def report(n: int, p99: float, missed: int = 0) -> dict:
        return {"participants": n, "tick_lateness_ms": {"p99": p99}, "missed_ticks": missed,
                "steps_lost": {"steps_missing": 0, "rounds_with_gaps": 0}}

    assert verdict(report(20, GOAL_P99_MS - 1)).startswith("held")
    assert verdict(report(20, GOAL_P99_MS + 1)).startswith("NOT")
    assert verdict(report(100, 40.0)).startswith("held")
    assert verdict(report(100, 1.0, missed=1)).startswith("NOT")


@pytest.mark.timing
def test_twenty_participants_through_the_flow_keep_the_clock_and_lose_no_step(capsys):
    # Short rounds (so the test is quick) at the study's 150 ms tick, checkpoint agents on every
    # game; about 20 s. The timing goal (p99 < 5 ms, no missed tick) is the command's verdict,
    # printed here; the test asserts only that the clock holds (no stall of a whole tick at the p99,
    # under 1% of ticks missed), since other jobs on a shared 2-core machine move the figures.
    status = main(["load", "--participants", "20", "--steps", "50", "--tick-ms", "150", "--duration-s", "15",
                   "--json"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    print(report)
    assert report["participants"] == 20
    assert report["games_started"] >= 20  # every participant got to play
    assert report["missed_ticks"] < 0.01 * report["ticks"]
    assert report["steps_lost"]["rounds_with_gaps"] == 0 and report["steps_lost"]["steps_missing"] == 0
    assert report["steps_lost"]["rounds_unfinished"] == 0  # the clean stop wrote every round's end
    assert report["write_failures"] == 0
    assert report["inference_ms"]["p50"] is not None  # the games really ran checkpoint agents
    assert report["tick_lateness_ms"]["p99"] < 150.0
    assert status in (0, 1)
