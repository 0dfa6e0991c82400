import pytest

from blacklion.protocol.machine import (
    TRANSITIONS,
    Link,
    ProtocolError,
    Role,
    State,
    allowed,
    next_state,
)

HAPPY = [
    (Role.NODE, "register"),
    (Role.CONTROLLER, "welcome"),
    (Role.CONTROLLER, "initialize"),
    (Role.NODE, "initialize_done"),
    (Role.CONTROLLER, "desired_names_request"),
    (Role.NODE, "desired_names"),
    (Role.CONTROLLER, "match_request"),
    (Role.NODE, "match_reply"),
    (Role.CONTROLLER, "ready_check"),
    (Role.NODE, "ready_done"),
    (Role.CONTROLLER, "tick"),
    (Role.NODE, "tock"),
    (Role.CONTROLLER, "tick"),
    (Role.NODE, "tock"),
    (Role.CONTROLLER, "finish"),
    (Role.NODE, "finish_done"),
]


def test_both_ends_track_the_same_state_through_a_whole_run():
    node, ctl = Link(Role.NODE), Link(Role.CONTROLLER)
    for sender, msg in HAPPY:
        (node.sent if sender is Role.NODE else node.received)(msg)
        (ctl.sent if sender is Role.CONTROLLER else ctl.received)(msg)
        assert node.state is ctl.state
    assert node.state is State.CLOSED


@pytest.mark.parametrize(
    "state,sender,msg",
    [
        (State.IDLE, Role.NODE, "tock"),
        (State.IDLE, Role.CONTROLLER, "tick"),
        (State.REGISTERED, Role.CONTROLLER, "tick"),  # no Tick before the readiness check
        (State.READY, Role.NODE, "tock"),  # Tock without a Tick
        (State.TICKING, Role.CONTROLLER, "tick"),  # two Ticks without a Tock
        (State.TICKING, Role.CONTROLLER, "finish"),  # Finish only when the node holds no Tick
        (State.CLOSED, Role.NODE, "error"),
        (State.MATCHING, Role.NODE, "desired_names"),
    ],
)
def test_out_of_order_messages_are_refused(state, sender, msg):
    with pytest.raises(ProtocolError, match=msg):
        next_state(state, sender, msg)


def test_error_closes_every_open_state_from_either_side():
    for s in State:
        for r in Role:
            if s is State.CLOSED:
                assert (s, r, "error") not in TRANSITIONS
            else:
                assert next_state(s, r, "error") is State.CLOSED


def test_finish_is_possible_wherever_the_controller_holds_the_turn():
    assert allowed(State.READY, Role.CONTROLLER) == [
        "error",
        "finish",
        "heartbeat",
        "inspect",
        "match_request",
        "tick",
    ]
    assert "finish" in allowed(State.REGISTERED, Role.CONTROLLER)
    assert "finish" not in allowed(State.READYING, Role.CONTROLLER)


def test_every_state_but_closed_has_a_way_forward():
    for s in State:
        if s is not State.CLOSED:
            moves = [m for (st, _, m) in TRANSITIONS if st is s and m != "error"]
            assert moves, s


def test_heartbeats_change_no_state():
    for s in State:
        for r in Role:
            if s in (State.IDLE, State.REGISTERING, State.CLOSED):
                assert (s, r, "heartbeat") not in TRANSITIONS
            else:
                assert next_state(s, r, "heartbeat") is s
