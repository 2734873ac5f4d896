"""A simple threshold detector written with pythonfmu (a toolchain other than ours).

Kinematic consistency over a sliding window of ``window`` samples: per joint,
the position difference against the integrated velocity channel, and the
velocity difference against the integrated acceleration channel (trapezoid
rule), each divided by the window's length::

    r_v[i] = (q_i(t) - q_i(t - W Ts) - trapz(dq_i)) / (W Ts)      rad/s
    r_a[i] = (dq_i(t) - dq_i(t - W Ts) - trapz(ddq_i)) / (W Ts)   rad/s2

A bias on a velocity channel shows in ``r_v`` for as long as it lasts, one on
an acceleration channel in ``r_a``; ``|r_v| > thr_v`` names the velocity
channel, ``|r_a| > thr_a`` the acceleration channel. A constant position bias
is invisible to any such relation (only its edges show, blamed on the
velocity channel): that is what a detector without a model of the arm
cannot see. No ``faulty[k]``, ``zhat`` or ``accommodate``: the slot's optional
ports are left out on purpose. Outputs are computed in ``do_step`` (pythonfmu).
"""
from collections import deque

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class pythreshold(Fmi2Slave):
    description = "kinematic-consistency threshold detector (sliding window), made with pythonfmu"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.z = [0.0] * 6
        self.alarm = False
        self.sensor = 0
        self.window = 10
        self.Ts = 0.01
        self.thr_v = 0.1
        self.thr_a = 0.5
        self.history = deque()
        for k in range(6):
            self.register_variable(Real(f"z[{k + 1}]", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda k=k: self.z[k], setter=lambda v, k=k: self._put(k, v)))
        self.register_variable(Boolean("alarm", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("sensor", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("window", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        for name in ("Ts", "thr_v", "thr_a"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def _put(self, k, v):
        self.z[k] = v

    def do_step(self, current_time, step_size):
        self.history.append(list(self.z))
        while len(self.history) > self.window + 1:
            self.history.popleft()
        self.alarm, self.sensor = False, 0
        if len(self.history) <= self.window:
            return True
        span = self.window * self.Ts
        h = list(self.history)
        worst = 1.0
        for i in (0, 1):
            for pos, vel, thr, channel in ((i, 2 + i, self.thr_v, 3 + i), (2 + i, 4 + i, self.thr_a, 5 + i)):
                integral = self.Ts * sum((a[vel] + b[vel]) / 2 for a, b in zip(h, h[1:]))
                r = (h[-1][pos] - h[0][pos] - integral) / span
                if abs(r) / thr > worst:
                    worst, self.alarm, self.sensor = abs(r) / thr, True, channel
        return True
