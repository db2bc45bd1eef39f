"""Output envelope of the compensation torque: absolute and rate limits, and the ramp-out.

Like a panda safety model bounds every actuator command, every torque the ECU sends passes
through here: the controller limits its own command (``TorqueEnvelope.limit``), and the
service applies ``OutputEnvelope`` last, to every ASC_TorqueComp it transmits (normal,
deadline, safe-state, and the ramp before the final frame), against the torque it last sent.

In the safe state and on stop the torque ramps out over ``ramp_out_s`` from full scale
(``max_abs_nm``), slower than the normal rate limit allows: a drop of the whole compensation
in one 20 ms cycle is itself the torque step that excites the shuffle.  The rate limit always
binds: after an online tightening of ``max_abs_nm`` a larger torque comes down at the rate
limit, not in one step.  The limits' values and why: README "Output envelope".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MIN_RAMP_OUT_S = 0.1   # the safe state takes at least this long from full scale to 0


@dataclass(frozen=True, slots=True)
class TorqueEnvelope:
    max_abs_nm: float
    max_rate_nm_s: float
    ramp_out_s: float      # safe state: time from full scale (max_abs_nm) to 0

    @classmethod
    def of(cls, section) -> TorqueEnvelope:
        """The envelope of an ``[envelope]`` config section (``ecu.config.EnvelopeSection``)."""
        return cls(section.max_abs_nm, section.max_rate_nm_s, section.ramp_out_s)

    @property
    def ramp_out_rate_nm_s(self) -> float:
        """The rate of the safe state's ramp to 0: full scale over ``ramp_out_s``, never
        faster than the rate limit."""
        return min(self.max_abs_nm / self.ramp_out_s, self.max_rate_nm_s)

    def limit(self, requested_nm: float, previous_nm: float, dt_s: float, *, ramping_out: bool = False) -> float:
        """Clamp ``requested_nm`` to |u| <= max_abs and |u - previous| <= rate * dt, at the
        ramp-out rate when ``ramping_out``.

        A non-finite request is treated as a request for zero: it can never pass.
        """
        if not math.isfinite(requested_nm):
            requested_nm = 0.0
        step = (self.ramp_out_rate_nm_s if ramping_out else self.max_rate_nm_s) * dt_s
        target = min(max(requested_nm, -self.max_abs_nm), self.max_abs_nm)
        return min(max(target, previous_nm - step), previous_nm + step)


class OutputEnvelope:
    """The last stage before the bus: every torque the ECU transmits, limited against the one
    it transmitted before (not against what the controller computed, which a deadline cycle,
    a stop or a recalibration may not have seen)."""

    def __init__(self, envelope: TorqueEnvelope, dt_s: float) -> None:
        self.envelope = envelope
        self._dt_s = dt_s
        self.sent_nm = 0.0            # the ECU starts at 0 Nm, and its receivers assume it

    def apply(self, requested_nm: float, *, ramping_out: bool) -> float:
        """The torque to send now; the reference of the next call."""
        self.sent_nm = self.envelope.limit(requested_nm, self.sent_nm, self._dt_s, ramping_out=ramping_out)
        return self.sent_nm

    def cycles_to_zero(self) -> int:
        """Ramp-out cycles until 0 Nm is reached from the torque sent last."""
        step = self.envelope.ramp_out_rate_nm_s * self._dt_s
        return math.ceil(abs(self.sent_nm) / step - 1e-9)
