"""Notices for the ground station: what the companion tells the pilot, rate-limited.

The daemon says in a MAVLink STATUSTEXT what it did and why (engaged, released, every
failsafe with the action taken, refusals that come from the vehicle's side), prefixed so the
pilot knows the companion speaks, not PX4. A ground station shows every STATUSTEXT and a
flood hides the one that matters: a token bucket bounds the rate (BURST at once, then
RATE_PER_S), and the same text again within REPEAT_S is dropped. Pure: the budget is a
frozen value, the clock is passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

PREFIX = "offboardd: "
BURST = 5
RATE_PER_S = 1.0
REPEAT_S = 5.0


@dataclass(frozen=True)
class Budget:
    tokens: float = float(BURST)
    t_s: float = -math.inf  # when tokens was last brought up to date
    last_text: str = ""
    last_text_t_s: float = -math.inf
    dropped: int = 0


def admit(b: Budget, text: str, now_s: float, burst: int = BURST, rate_per_s: float = RATE_PER_S,
          repeat_s: float = REPEAT_S) -> tuple[Budget, bool]:
    """May ``text`` go out now? Returns the new budget and the answer."""
    tokens = min(float(burst), b.tokens + (now_s - b.t_s) * rate_per_s) if math.isfinite(b.t_s) else float(burst)
    if text == b.last_text and now_s - b.last_text_t_s < repeat_s:
        return replace(b, tokens=tokens, t_s=now_s, dropped=b.dropped + 1), False
    if tokens < 1.0:
        return replace(b, tokens=tokens, t_s=now_s, dropped=b.dropped + 1), False
    return Budget(tokens - 1.0, now_s, text, now_s, b.dropped), True


def line(text: str) -> str:
    """The STATUSTEXT as sent: the prefix, then the text."""
    return PREFIX + text
