"""Manipulators: scheduled changes of parameters and inputs during a run.

:meth:`cosim.api.System.override` records ``(t, "component.variable", value)``;
:func:`cosim.algorithm.schedule_events` turns each into an event at the
component's first communication point at or after ``t``:

- a tunable parameter or an unconnected input is set there (``fmi2Set*``);
- a connected input is switched from its connection to the constant value
  (the schedule's set op reads a dedicated buffer slot from then on).

Fixed parameters cannot change during a run (FMI 2); set them before it.
This module adds helpers that build common override sets.
"""

from __future__ import annotations


def sensor_fault(system, slot: int, sensor: int, kind: int, size: float, t_on: float, t_off: float):
    """Configure fault slot ``slot`` of the ``sensors`` component before the run.

    Parameters
    ----------
    system : cosim.api.System
    slot : int
        1..4.
    sensor : int
        Channel 1..6 (0 disables the slot).
    kind : int
        1 bias, 2 drift, 3 stuck, 4 gain.
    size, t_on, t_off : float
    """
    prefix = f"sensors.fault[{slot}]"
    system.set(f"{prefix}.sensor", int(sensor))
    system.set(f"{prefix}.kind", int(kind))
    system.set(f"{prefix}.size", float(size))
    system.set(f"{prefix}.t_on", float(t_on))
    system.set(f"{prefix}.t_off", float(t_off))
    return system


def step_input(system, target: str, t: float, value):
    """Hold ``target`` (an input, connected or not) at ``value`` from ``t`` on."""
    return system.override(t=t, target=target, value=value)
