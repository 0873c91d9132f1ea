"""Per-connection admission of operator inputs: a token-bucket rate limit, and the checks an input passes before
it is forwarded (it parses, its values are usable, its sequence number is new). Pure, clock injected."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from vrx.v1 import input_pb2
from vrx_sim.control.inputs import validate
from vrx_sim.errors import InputRejected

# Reasons a message is rejected (the label of the rejected-messages metric).
MALFORMED = "malformed"
OVERSIZED = "oversized"
NON_FINITE = "non_finite"
OUT_OF_RANGE = "out_of_range"
REPLAYED = "replayed"
RATE = "rate"
NO_SESSION = "no_session"
REASONS = (MALFORMED, OVERSIZED, NON_FINITE, OUT_OF_RANGE, REPLAYED, RATE, NO_SESSION)


@dataclass
class TokenBucket:
    """rate_per_s sustained, burst at once. Refusals within the last second are counted: abusive() says when a
    client sent more than twice the rate for a second, which closes its connection."""

    rate_per_s: float
    burst: int
    clock: Callable[[], float] = time.monotonic
    tokens: float = field(init=False)
    _last: float = field(init=False)
    _window_start: float = field(init=False)
    _window_refused: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.tokens = float(self.burst)
        self._last = self._window_start = self.clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(float(self.burst), self.tokens + (now - self._last) * self.rate_per_s)
        self._last = now
        if now - self._window_start >= 1.0:
            self._window_start, self._window_refused = now, 0
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self._window_refused += 1
        return False

    def abusive(self) -> bool:
        return self._window_refused > self.rate_per_s


@dataclass
class InputCheck:
    """Admission of one connection's inputs: the last forwarded sequence number and what was refused."""

    last_seq: int = 0

    def admit(self, msg: input_pb2.OperatorInput) -> str | None:
        """None if msg may be forwarded, else the rejection reason (REASONS)."""
        if msg.seq <= self.last_seq:
            return REPLAYED
        try:
            validate(msg)
        except InputRejected as exc:
            return NON_FINITE if "non-finite" in exc.reason else OUT_OF_RANGE
        self.last_seq = msg.seq
        return None
