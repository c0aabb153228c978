"""hil.can.supervision: the AUTOSAR-style profile check per frame and state machine per message."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can.supervision import E2EParams, E2EState, FrameStatus, MessageSupervisor, check_counter
from hil.errors import HilError

DT = 0.1


def sup(**kw: float) -> MessageSupervisor:
    return MessageSupervisor(E2EParams(**kw), cycle_s=DT)


def run(s: MessageSupervisor, frames: list[int | str | None]) -> list[tuple[FrameStatus, bool]]:
    """One period per item: a counter (valid CRC), "crc" (a corrupt frame), None (no frame).
    Returns (period status, usable) per period."""
    out = []
    for k, f in enumerate(frames):
        t = k * DT
        if f == "crc":
            s.frame(t, error=FrameStatus.CRC_ERROR)
        elif f is not None:
            s.frame(t, counter=int(f) % 16)
        out.append((s.tick(t), s.usable()))
    return out


def test_counter_check_follows_profile_1_2() -> None:
    assert check_counter(5, None, 2) == FrameStatus.OK
    assert check_counter(6, 5, 2) == FrameStatus.OK
    assert check_counter(0, 15, 2) == FrameStatus.OK
    assert check_counter(5, 5, 2) == FrameStatus.REPEATED
    assert check_counter(7, 5, 2) == FrameStatus.OK_SOME_LOST
    assert check_counter(8, 5, 2) == FrameStatus.WRONG_SEQUENCE
    assert check_counter(1, 14, 3) == FrameStatus.OK_SOME_LOST


def test_first_frame_makes_the_message_valid_at_once() -> None:
    s = sup()
    assert s.state == E2EState.NODATA and not s.usable()
    ((status, usable),) = run(s, [3])
    assert status == FrameStatus.OK and usable and s.state == E2EState.VALID


def test_a_valid_frame_after_a_corrupt_one_is_accepted_and_nothing_falls_back() -> None:
    """The bug of issue 11: the frame after a bad-CRC frame was rejected as a counter error."""
    s = sup()
    res = run(s, [0, 1, "crc", 3, 4, 5])
    assert [r[0] for r in res] == [
        FrameStatus.OK,
        FrameStatus.OK,
        FrameStatus.CRC_ERROR,
        FrameStatus.OK_SOME_LOST,
        FrameStatus.OK,
        FrameStatus.OK,
    ]
    assert all(u for _, u in res), "a single corrupt frame is held over, never a fallback"
    assert s.state == E2EState.VALID


def test_every_seventh_frame_corrupt_never_invalidates() -> None:
    s = sup()
    frames = ["crc" if k % 7 == 6 else k for k in range(200)]
    res = run(s, frames)
    assert all(u for _, u in res)


def test_a_long_drop_holds_then_falls_back_then_recovers() -> None:
    p = E2EParams()
    s = sup()
    frames: list[int | str | None] = list(range(10)) + [None] * 10 + list(range(10, 30))
    res = run(s, frames)
    usable = [u for _, u in res]
    # held for hold_periods periods after the last valid frame (k=9), then the safe state
    assert usable[10 : 10 + p.hold_periods] == [True] * p.hold_periods
    assert not any(usable[10 + p.hold_periods : 20])
    # timeout reported once more than timeout_cycles periods passed without a valid frame
    statuses = [r[0] for r in res]
    assert FrameStatus.TIMEOUT in statuses[10:20]
    first_timeout = statuses.index(FrameStatus.TIMEOUT)
    assert first_timeout - 9 == int(p.timeout_cycles) + 1  # within timeout + one period
    # back to VALID after min_ok_state_invalid good periods (the frame after the gap resyncs)
    back = usable.index(True, 20)
    assert back - 20 == p.min_ok_state_invalid - 1
    assert all(usable[back:])


def test_a_frozen_counter_is_repeated_data_and_ends_in_the_safe_state() -> None:
    s = sup()
    res = run(s, list(range(10)) + [9] * 10 + list(range(10, 20)))
    assert [r[0] for r in res[10:20]] == [FrameStatus.REPEATED] * 10
    assert not any(u for _, u in res[10 + E2EParams().hold_periods : 20])
    assert res[-1][1]


def test_params_are_checked_with_their_names() -> None:
    with pytest.raises(HilError, match="config e2e.max_delta_counter"):
        E2EParams(max_delta_counter=0)
    with pytest.raises(HilError, match="config e2e.min_ok_state_valid"):
        E2EParams(window_size=2, min_ok_state_valid=3)


@given(st.lists(st.one_of(st.integers(0, 15), st.just("crc"), st.none()), max_size=80))
def test_state_machine_never_raises_and_usable_implies_valid(frames: list) -> None:
    s = sup()
    for k, f in enumerate(frames):
        if f == "crc":
            s.frame(k * DT, error=FrameStatus.CRC_ERROR)
        elif f is not None:
            assert s.frame(k * DT, counter=f) in FrameStatus
        assert isinstance(s.tick(k * DT), FrameStatus)
        if s.usable():
            assert s.state == E2EState.VALID and s.periods_since_valid <= s.params.hold_periods
