"""Simulated sensing and its faults (pure numpy, no rclpy): what the driver reports.

The encoder reading of the knees with injected faults (stuck, offset, slipping, noise, NaN) and
the delivery of
the readings (added latency, dropped messages), seeded: the simulated driver node and the
control loop draw from one generator in the same order, so a seed gives the same faults.
"""

from __future__ import annotations

import collections
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

__all__ = ["SensorFaults"]


class SensorFaults:
    """Encoder faults and the delivery line of the driver's readings.

    Parameters
    ----------
    p : Mapping
        ``fault_encoder_stuck``, ``fault_encoder_noise_rad`` (rad, standard deviation),
        ``fault_encoder_nan``, ``fault_encoder_offset_rad`` (rad, added to the reading),
        ``fault_encoder_slip_rad_s`` (rad/s: the reading drifts at this rate, one period of it
        per reading, and keeps what it slipped; the rate reads it too), ``fault_latency_s``
        (s), ``fault_drop_rate`` (0..1); read at each call (a parameter change acts at once).
    seed : int
        Seed of the generator (``fault_seed``).
    """

    def __init__(self, p: Mapping, seed: int) -> None:
        self.p = p
        self.rng = np.random.default_rng(seed)
        self.stuck_q: NDArray | None = None
        self.stuck_qd: NDArray | None = None
        self.slip_rad = 0.0  # what the encoder has slipped so far (rad)
        self.outbox: collections.deque = collections.deque()

    def read(self, q: NDArray) -> NDArray:
        """The encoders' reading (2,) rad of the true knee angles ``q`` (2,)."""
        p = self.p
        q = np.array(q, dtype=float)
        if p["fault_encoder_stuck"]:
            self.stuck_q = q if self.stuck_q is None else self.stuck_q
            q = self.stuck_q.copy()
        else:
            self.stuck_q = None
        slip = p.get("fault_encoder_slip_rad_s", 0.0)
        if slip:
            self.slip_rad += slip / p["rate_hz"]
        q = q + (p.get("fault_encoder_offset_rad", 0.0) + self.slip_rad)
        if p["fault_encoder_noise_rad"] > 0:
            q = q + self.rng.normal(0.0, p["fault_encoder_noise_rad"], 2)
        if p["fault_encoder_nan"]:
            q = np.full(2, np.nan)
        return q

    def read_rate(self, qd: NDArray) -> NDArray:
        """The encoders' knee rates (2,) rad/s of the true ones ``qd``: held with a stuck
        encoder, plus a slipping one's drift rate."""
        qd = np.array(qd, dtype=float)
        if self.p["fault_encoder_stuck"]:
            self.stuck_qd = qd if self.stuck_qd is None else self.stuck_qd
            return self.stuck_qd.copy()
        self.stuck_qd = None
        return qd + self.p.get("fault_encoder_slip_rad_s", 0.0)

    def send(self, now_s: float, item) -> list:
        """Queue ``item`` at ``now_s`` (monotonic s); the items due now (held
        ``fault_latency_s``, oldest first), less the ones dropped (``fault_drop_rate``)."""
        p = self.p
        self.outbox.append((now_s, item))
        out = []
        while self.outbox and now_s - self.outbox[0][0] >= p["fault_latency_s"]:
            _, x = self.outbox.popleft()
            if p["fault_drop_rate"] > 0 and self.rng.random() < p["fault_drop_rate"]:
                continue
            out.append(x)
        return out
