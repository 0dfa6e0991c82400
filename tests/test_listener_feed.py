"""The listener feed (protocol/feed.py): conflated to the newest frames of each name at most
every listener Tick period, or every frame ("all"); and in a real run, what each gives."""

from __future__ import annotations

import json
import time

import pytest
from test_runs import go, node, scen

from blacklion.protocol.feed import ListenerFeed


def frames(name: str, tick: int) -> list[bytes]:
    return [name.encode() + b"\0", f"{name}@{tick}".encode()]


def test_latest_sends_the_newest_of_each_name_once_per_interval():
    f = ListenerFeed("latest", interval_s=0.25)  # times in binary fractions: exact sums
    f.put(frames("a", 0))
    assert f.take(10.0) == [frames("a", 0)]  # nothing sent for a while: at once
    for k in (1, 2, 3):
        f.put(frames("a", k))
        f.put(frames("b", k))
    assert f.deadline() == 10.25
    assert f.take(10.125) == []  # within the interval: held
    assert f.take(10.25) == [frames("a", 3), frames("b", 3)]  # newest, in first-put order
    assert f.conflated == 4 and f.deadline() is None and f.take(11.0) == []


def test_probes_pass_at_once_and_the_end_of_the_ticking_flushes():
    f = ListenerFeed("latest", interval_s=0.02)
    f.take(0.0)
    f.sent_at = 5.0
    f.put(frames("a", 7))
    probe = [b"\x01ready\0viz\0", b"hello"]
    f.put(probe)
    assert f.deadline() == float("-inf")  # something to send now
    assert f.take(5.001) == [probe]  # the probe, not the held data
    assert f.take(5.002, force=True) == [frames("a", 7)]


def test_all_sends_every_frame_in_order():
    f = ListenerFeed("all", interval_s=0.02)
    sent = [frames("a", k) for k in range(5)] + [frames("b", 0)]
    for s in sent:
        f.put(s)
    assert f.take(0.0) == sent and f.conflated == 0 and f.held == {}


def test_an_unknown_feed_is_refused():
    with pytest.raises(ValueError, match="'everything'"):
        ListenerFeed("everything")


@pytest.mark.parametrize("feed", ["latest", "all"])
def test_a_listener_on_either_feed_sees_the_run(tmp_path, feed):
    """500 ticks at maximum pace (far more than one per 20 ms): on "latest" the controller
    replaces held frames by newer ones, on "all" it sends every one; the listener sees data on
    both, and the recording is the same."""
    viz = node(
        "viz",
        "routers_for_tests:Viz",
        kind="listener",
        subscribe=["a.x"],
        report=str(tmp_path / "v.json"),
    )
    nodes = [node("a", subscribe=["a.x"]), viz]
    s = scen(
        tmp_path, "unix", nodes, dt=0.001, duration=0.5, controller=f'listener_feed = "{feed}"'
    )
    summary, run_dir = go(s, tmp_path)
    assert summary["status"] == "completed", summary["error"]
    conflated = summary["stats"]["listener_conflated"]
    assert conflated > 0 if feed == "latest" else conflated == 0
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["reason"] == "completed" and 0 < v["count"] <= 500
    assert len((run_dir / "recording.blr").read_bytes()) > 0


def test_a_bad_listener_feed_names_the_field(tmp_path):
    from blacklion.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="controller.listener_feed.*'latest', 'all'"):
        scen(tmp_path, "unix", [node("a")], controller='listener_feed = "some"')


def test_a_halted_run_still_sends_the_held_data(tmp_path, procs):
    """At maximum pace the feed holds frames for up to 20 ms. At a breakpoint nothing else
    wakes the controller, and the held frames must still go out: while the run waits before
    Tick(20), the listener gets tick 20's data, published early in Tock(19): the state at
    the halt, what a person pausing a run looks at."""
    from test_ctl import connect, finish, scenario, start

    seen = tmp_path / "seen.txt"
    path = scenario(tmp_path, "halt", extra="[[breakpoints]]\nat = 0.2\n")  # nodes a and b
    viz = node(
        "viz", "routers_for_tests:Newest", kind="listener", subscribe=["a.x"], file=str(seen)
    )
    path.write_text(path.read_text() + viz)
    out = tmp_path / "halt-run"
    p = start(path, out)
    procs.append(p)
    c = connect(p, out)
    assert c.wait_halted()["tick"] == 20
    deadline = time.monotonic() + 10.0
    while (newest := seen.read_text() if seen.exists() else None) != "20":
        assert time.monotonic() < deadline, f"the listener's newest tick at the halt: {newest}"
        time.sleep(0.01)  # polling the listener's file, with a deadline
    assert c("resume")["ok"]
    res = finish(p)
    assert res["rc"] == 0, res["stderr"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
