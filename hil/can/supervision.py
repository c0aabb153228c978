"""E2E supervision as AUTOSAR E2E profiles 1/2 do it: a check per frame, a state per message.

Per frame (:func:`check_counter`, and the CRC check of the caller), the profile check:

- ``OK``: CRC right, counter = last valid + 1 (mod 16), or the first frame after NODATA or a
  timeout (the receiver syncs on it);
- ``OK_SOME_LOST``: CRC right, counter jumped by 2..``max_delta_counter``: frames were lost, this
  one is accepted (a valid frame after a lost or corrupt one is not thrown away);
- ``REPEATED``: CRC right, same counter as the last valid frame (stale data, not used);
- ``WRONG_SEQUENCE``: CRC right, counter jumped by more than ``max_delta_counter`` (rejected; the
  frame becomes the counter reference, so a sender that resets its counter is re-acquired on its
  next frame);
- ``CRC_ERROR``: CRC wrong (AUTOSAR's E2E_P_ERROR; rejected, changes nothing);
- ``NO_NEW_DATA``: no frame of the message arrived in a period; ``TIMEOUT`` once none was valid for
  longer than the message's timeout.

Per message, once per consumer period (:meth:`MessageSupervisor.tick`), the E2E state machine
(AUTOSAR E2E_SMCheck) over the statuses of the last ``window_size`` periods:
NODATA -> INIT on the first valid frame; INIT -> VALID with at least ``min_ok_state_init`` OK and
at most ``max_error_state_init`` errors in the window, -> INVALID with more errors; VALID stays
VALID while the window has at least ``min_ok_state_valid`` OK and at most ``max_error_state_valid``
errors, else INVALID; INVALID -> VALID with ``min_ok_state_invalid`` OK and at most
``max_error_state_invalid`` errors. OK and OK_SOME_LOST count as OK; CRC_ERROR, WRONG_SEQUENCE,
NO_NEW_DATA and TIMEOUT as errors; REPEATED as neither.

The consumer's reaction (:meth:`MessageSupervisor.usable`): the last valid value is used while the
message is VALID (or INIT with data) and its last valid frame is at most ``hold_periods`` periods
old; otherwise the consumer goes to its safe state (the VCU: zero torque; the plant's MCUs: zero
torque, its brake controller: hydraulic fallback) and resumes as soon as the message is VALID
again. The parameters are the vehicle configuration's ``[e2e]`` table.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

from hil.can.e2e import COUNTER_MODULO
from hil.errors import HilError

__all__ = [
    "E2EParams",
    "E2EState",
    "FrameStatus",
    "MessageSupervisor",
    "check_counter",
]


class FrameStatus(IntEnum):
    """Outcome of the profile check of one frame, or of one period without a frame."""

    OK = 0
    OK_SOME_LOST = 1
    REPEATED = 2
    WRONG_SEQUENCE = 3
    CRC_ERROR = 4
    WRONG_LENGTH = 5
    OUT_OF_RANGE = 6  # a signal outside its DBC range (a plausibility check, CRC right)
    NO_NEW_DATA = 7
    TIMEOUT = 8

    @property
    def is_ok(self) -> bool:
        """Counts as OK in the state machine's window (the frame's data is used)."""
        return self in _OK

    @property
    def is_error(self) -> bool:
        """Counts as an error in the state machine's window."""
        return self in _ERROR


class E2EState(IntEnum):
    """AUTOSAR E2E state machine states of one message at one receiver."""

    NODATA = 0
    INIT = 1
    VALID = 2
    INVALID = 3


@dataclass(frozen=True, slots=True)
class E2EParams:
    """E2E check and state machine parameters (AUTOSAR names), one set for every message."""

    #: largest accepted counter jump (1: no loss tolerated; 2: one lost frame, ...)
    max_delta_counter: int = 2
    #: statuses (periods) the state machine looks back over
    window_size: int = 4
    min_ok_state_init: int = 1
    max_error_state_init: int = 1
    min_ok_state_valid: int = 1
    max_error_state_valid: int = 3
    min_ok_state_invalid: int = 3
    max_error_state_invalid: int = 1
    #: the consumer keeps the last valid value this many periods, then takes its safe state
    hold_periods: int = 3
    #: a message with no valid frame for this many cycle times is timed out
    timeout_cycles: float = 5.0

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta_counter < COUNTER_MODULO:
            raise HilError(
                f"config e2e.max_delta_counter = {self.max_delta_counter}: expected 1..{COUNTER_MODULO - 1}"
            )
        if self.window_size < 1:
            raise HilError(f"config e2e.window_size = {self.window_size}: expected >= 1")
        for name in ("min_ok_state_init", "min_ok_state_valid", "min_ok_state_invalid"):
            v = getattr(self, name)
            if not 1 <= v <= self.window_size:
                raise HilError(
                    f"config e2e.{name} = {v}: expected 1..window_size ({self.window_size})"
                )
        for name in ("max_error_state_init", "max_error_state_valid", "max_error_state_invalid"):
            v = getattr(self, name)
            if not 0 <= v <= self.window_size:
                raise HilError(
                    f"config e2e.{name} = {v}: expected 0..window_size ({self.window_size})"
                )
        if self.hold_periods < 0:
            raise HilError(f"config e2e.hold_periods = {self.hold_periods}: expected >= 0")
        if not self.timeout_cycles > 0:
            raise HilError(f"config e2e.timeout_cycles = {self.timeout_cycles}: expected > 0")


def check_counter(counter: int, last_valid: int | None, max_delta_counter: int) -> FrameStatus:
    """Profile check of a frame whose CRC is right: its counter against the last valid one
    (None: no reference, after NODATA or a timeout)."""
    if last_valid is None:
        return FrameStatus.OK
    delta = (counter - last_valid) % COUNTER_MODULO
    if delta == 0:
        return FrameStatus.REPEATED
    if delta == 1:
        return FrameStatus.OK
    if delta <= max_delta_counter:
        return FrameStatus.OK_SOME_LOST
    return FrameStatus.WRONG_SEQUENCE


@dataclass(slots=True)
class MessageSupervisor:
    """The E2E state of one message at one receiver: frame checks in, a state per period out."""

    params: E2EParams
    cycle_s: float
    state: E2EState = E2EState.NODATA
    #: counter of the last frame with a right CRC that was taken as reference
    ref_counter: int | None = None
    #: time of the last valid (OK / OK_SOME_LOST) frame
    last_valid_s: float | None = None
    #: the worst status of frames received since the last tick, None if none arrived
    pending: FrameStatus | None = None
    pending_ok: bool = False
    #: periods since the last valid frame (0: this period had one)
    periods_since_valid: int = 0
    window: deque[FrameStatus] = field(init=False)
    #: the status of the last completed period
    last_status: FrameStatus = FrameStatus.NO_NEW_DATA
    #: OK and error statuses in the window (kept as statuses enter and leave it)
    window_oks: int = 0
    window_errors: int = 0
    #: no valid frame for this long: timed out (timeout_cycles x the cycle time)
    timeout_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.window = deque(maxlen=self.params.window_size)
        self.timeout_s = self.params.timeout_cycles * self.cycle_s

    def _timed_out(self, now_s: float) -> bool:
        last = self.last_valid_s
        return last is not None and now_s - last > self.timeout_s + 1e-9

    def frame(self, now_s: float, counter: int | None = None,
              error: FrameStatus | None = None) -> FrameStatus:  # fmt: skip
        """Check one frame received at ``now_s``: ``counter`` for a frame whose CRC is right,
        else ``error`` (CRC_ERROR, WRONG_LENGTH, OUT_OF_RANGE). Returns its status; valid frames become the
        reference and the last valid value."""
        if error is not None:
            status = error
        elif counter is None:
            raise ValueError("MessageSupervisor.frame: a counter or an error status is needed")
        else:
            ref = self.ref_counter
            if self._timed_out(now_s):
                # timed out: resync on this frame, unless the sender is stuck on its counter
                status = FrameStatus.REPEATED if counter == ref else FrameStatus.OK
            else:
                status = check_counter(counter, ref, self.params.max_delta_counter)
            if status is not FrameStatus.REPEATED:
                self.ref_counter = counter
            if status in _OK:
                self.last_valid_s = now_s
                self.pending_ok = True
                if self.state == E2EState.NODATA:
                    self.state = E2EState.INIT
        if self.pending is None or _worse(status, self.pending):
            self.pending = status
        return status

    def tick(self, now_s: float) -> FrameStatus:
        """Close one consumer period at ``now_s``: the period's status enters the window and
        the state machine steps. Returns the period's status."""
        if self.pending_ok:
            p = self.pending
            # a valid frame after a bad one in the same period: the data is good, some was lost
            status = p if p is not None and p in _OK else FrameStatus.OK_SOME_LOST
            self.periods_since_valid = 0
        else:
            self.periods_since_valid += 1
            if self.pending is not None:
                status = self.pending
            elif self._timed_out(now_s):
                status = FrameStatus.TIMEOUT
            else:
                status = FrameStatus.NO_NEW_DATA
        self.pending, self.pending_ok = None, False
        self.last_status = status
        if self.state == E2EState.NODATA:
            return status
        w = self.window
        if len(w) == w.maxlen:  # the oldest status leaves the window
            old = w[0]
            self.window_oks -= old in _OK
            self.window_errors -= old in _ERROR
        w.append(status)
        self.window_oks += status in _OK
        self.window_errors += status in _ERROR
        oks, errs = self.window_oks, self.window_errors
        p = self.params
        if self.state == E2EState.INIT:
            if errs <= p.max_error_state_init and oks >= p.min_ok_state_init:
                self.state = E2EState.VALID
            elif errs > p.max_error_state_init:
                self.state = E2EState.INVALID
        elif self.state == E2EState.VALID:
            if not (errs <= p.max_error_state_valid and oks >= p.min_ok_state_valid):
                self.state = E2EState.INVALID
        elif errs <= p.max_error_state_invalid and oks >= p.min_ok_state_invalid:
            self.state = E2EState.VALID
        return status

    def usable(self) -> bool:
        """Whether the consumer may use the last valid value now (VALID and not older than the
        hold tolerance); False means: take the safe state."""
        return (
            self.state == E2EState.VALID
            and self.last_valid_s is not None
            and self.periods_since_valid <= self.params.hold_periods
        )


_OK = frozenset({FrameStatus.OK, FrameStatus.OK_SOME_LOST})
_ERROR = frozenset(set(FrameStatus) - _OK - {FrameStatus.REPEATED})

_SEVERITY = {
    FrameStatus.OK: 0,
    FrameStatus.OK_SOME_LOST: 1,
    FrameStatus.REPEATED: 2,
    FrameStatus.NO_NEW_DATA: 3,
    FrameStatus.WRONG_SEQUENCE: 4,
    FrameStatus.WRONG_LENGTH: 5,
    FrameStatus.OUT_OF_RANGE: 6,
    FrameStatus.CRC_ERROR: 7,
    FrameStatus.TIMEOUT: 8,
}


def _worse(a: FrameStatus, b: FrameStatus) -> bool:
    return _SEVERITY[a] > _SEVERITY[b]
