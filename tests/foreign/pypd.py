"""A PD joint controller written with pythonfmu (a toolchain other than ours).

``tau = Kp (qd - q) + Kv (dqd - dq)``, computed inside ``do_step`` as
pythonfmu requires: the torque read at a communication point is the one
computed from the inputs of the previous point (one step of delay in a
Gauss-Seidel loop). Ports and parameters carry the controller slot's names;
pythonfmu 0.7 writes no units.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

INPUTS = [f"{s}[{i}]" for s in ("qd", "dqd", "ddqd", "q", "dq") for i in (1, 2)]


class pypd(Fmi2Slave):
    description = "PD joint control, tau = Kp (qd - q) + Kv (dqd - dq), made with pythonfmu"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values = {name: 0.0 for name in INPUTS}
        self.values.update({"Kp[1]": 200.0, "Kp[2]": 200.0, "Kv[1]": 10.0, "Kv[2]": 10.0,
                            "tau[1]": 0.0, "tau[2]": 0.0})
        for name in ("Kp[1]", "Kp[2]", "Kv[1]", "Kv[2]"):
            self._register(name, Fmi2Causality.parameter, Fmi2Variability.tunable)
        for name in INPUTS:
            self._register(name, Fmi2Causality.input, Fmi2Variability.continuous)
        for name in ("tau[1]", "tau[2]"):
            self._register(name, Fmi2Causality.output, Fmi2Variability.continuous)

    def _register(self, name, causality, variability):
        v = self.values

        def get():
            return v[name]

        def put(x):
            v[name] = x

        self.register_variable(Real(name, causality=causality, variability=variability,
                                    getter=get, setter=put))

    def do_step(self, current_time, step_size):
        v = self.values
        for i in (1, 2):
            v[f"tau[{i}]"] = (v[f"Kp[{i}]"] * (v[f"qd[{i}]"] - v[f"q[{i}]"])
                              + v[f"Kv[{i}]"] * (v[f"dqd[{i}]"] - v[f"dq[{i}]"]))
        return True
