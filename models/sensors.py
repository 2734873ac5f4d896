"""The sensors block: sample-and-hold, deterministic Gaussian noise, fault injection.

docs/blocks.md, *sensors*. Inputs are the true ``q, q', q''``; outputs the six
measured channels ``z = [q1, q2, q1', q2', q1'', q2'']`` and the ground truth
``fault_active[1..6]``.

Per sample instant ``t_k`` (the discrete update, see :mod:`models.block`)
------------------------------------------------------------------------
1. **noise**: six standard normal numbers ``n`` are drawn, ``value = true +
   sigma * n``. Noise comes *first*: a fault acts on what the sensor would
   have delivered (a stuck sensor freezes one noisy reading and is then
   noise-free, a gain fault scales the noise too).
2. **faults**, slot by slot in order ``i = 1..4`` (several slots may hit the
   same channel; each acts on the result of the slots before it). A slot is
   *on* at ``t_k`` when ``fault[i].sensor`` is 1..6 and
   ``t_on - tol <= t_k < t_off - tol`` with ``tol =`` :data:`TIME_TOLERANCE`
   (``t_k`` is ``k * Ts`` in floating point, so an onset at ``1.05`` is hit
   by sample 105 even if ``105 * 0.01`` rounds below it). While on, with
   ``x`` the channel's value entering the slot:

   ===========  =========================================================
   kind 1 bias  ``x + size``
   kind 2 drift ``x + size * (t_k - t_on)``
   kind 3 stuck ``x`` as it was at the slot's first active sample, held
   kind 4 gain  ``x * (1 + size)``
   other        no effect (initialization refuses it for a used slot)
   ===========  =========================================================

   ``fault_active[c]`` is true when any slot is on for channel ``c`` (the
   schedule, whatever the size).
3. the results are held until the next sample instant.

Noise generator
---------------
L'Ecuyer's (1988) combined multiplicative congruential generator, moduli
``2147483563`` and ``2147483399``, multipliers ``40014`` and ``40692``, carried
as exact integers in doubles: every product stays below ``2**53`` and
``fmod`` of exact integers is exact, so the arithmetic CasADi generates in C
gives the same bits as CasADi's own evaluation. The uniform is
``(s1 - s2) mod (m1 - 1)`` over ``m1`` (strictly inside (0, 1)); three
Box-Muller pairs (``sqrt(-2 log u_a) cos/sin(2 pi u_b)``) give the six normals,
channels (1, 2), (3, 4), (5, 6). A sample uses six uniforms.

Seeds are streams: ``seed`` (Integer, ``0 <= seed < 2**31``) starts the
generator ``seed * 2**``:data:`STREAM_SHIFT` draws after the fixed state
:data:`START_STATE` (a jump-ahead by the seed's binary digits, done in
``initial`` with a split multiplication so that it stays exact), so two
seeds give non-overlapping runs of ``2**28`` uniforms (5 days of samples at 10 ms)
instead of the correlated sequences neighbouring LCG seeds would give.

Unused fault slots have ``sensor = 0``; their other defaults (bias, size 0,
``t_on = 0``, ``t_off =`` :data:`T_OFF_NEVER`) make setting only ``sensor``
and ``size`` a permanent fault from the start. All fault parameters are
tunable; a slot retuned while active keeps its stuck value.
"""
from __future__ import annotations

import math

import casadi as ca

from models.block import Block, Check, Named, Variable, make_functions, symbols, vector_variables
from models.channels import CHANNELS, SAMPLE_PERIOD, SIGMA_DEFAULT, UNITS  # noqa: F401  (re-exported)

#: Number of fault slots.
N_SLOTS = 4
#: Fault kinds.
BIAS, DRIFT, STUCK, GAIN = 1, 2, 3, 4
#: Tolerance (s) of the fault window comparisons at sample instants.
TIME_TOLERANCE = 1e-9
#: Default ``t_off``: never.
T_OFF_NEVER = 1e30

#: L'Ecuyer (1988) combined generator: (modulus, multiplier) per component.
LCG = ((2147483563, 40014), (2147483399, 40692))
#: Generator state of stream 0.
START_STATE = (12345, 67890)
#: Seed ``s`` starts ``s * 2**STREAM_SHIFT`` draws after :data:`START_STATE`.
STREAM_SHIFT = 28
#: Seeds are Integers below ``2**SEED_BITS``.
SEED_BITS = 31

_N = len(CHANNELS)


# --------------------------------------------------------------------------- PRNG
def _mulmod(s, a: int, m: int):
    """``a * s mod m`` exactly in doubles for ``a, s < m < 2**31`` (16-bit split)."""
    hi, lo = divmod(a, 1 << 16)
    r = ca.fmod(hi * s, m)            # < 2**46
    r = ca.fmod(r * (1 << 16), m)     # < 2**47
    return ca.fmod(r + lo * s, m)     # < 2**48


def seeded_state(seed):
    """Generator state ``(s1, s2)`` of stream ``seed`` (CasADi expression).

    Parameters
    ----------
    seed : casadi.SX
        Non-negative integer value below ``2**31``.

    Returns
    -------
    tuple of casadi.SX
        Both component states, exact integers in ``[1, m - 1]``.
    """
    state = []
    for (m, a), s0 in zip(LCG, START_STATE):
        s = ca.SX(s0)
        for b in range(SEED_BITS):
            bit = ca.fmod(ca.floor(seed / 2.0**b), 2)
            jump = pow(a, 2 ** (STREAM_SHIFT + b), m)
            s = ca.if_else(bit > 0.5, _mulmod(s, jump, m), s)
        state.append(s)
    return tuple(state)


def uniform(s1, s2):
    """One uniform number in (0, 1) and the advanced state.

    Returns
    -------
    u, s1, s2 : casadi.SX
    """
    (m1, a1), (m2, a2) = LCG
    s1 = ca.fmod(a1 * s1, m1)
    s2 = ca.fmod(a2 * s2, m2)
    d = s1 - s2
    d = ca.if_else(d < 1, d + (m1 - 1), d)
    return d / m1, s1, s2


def normals(s1, s2, n: int = _N):
    """``n`` (even) standard normal numbers by Box-Muller, and the advanced state.

    Returns
    -------
    list of casadi.SX, casadi.SX, casadi.SX
    """
    out = []
    for _ in range(n // 2):
        ua, s1, s2 = uniform(s1, s2)
        ub, s1, s2 = uniform(s1, s2)
        r = ca.sqrt(-2 * ca.log(ua))
        w = (2 * math.pi) * ub
        out += [r * ca.cos(w), r * ca.sin(w)]
    return out, s1, s2


# --------------------------------------------------------------------------- block
def _parameters():
    pars = [Variable("Ts", "sample period", "s", SAMPLE_PERIOD)]
    pars += [Variable(f"sigma[{i}]", f"noise standard deviation of channel {i} ({CHANNELS[i - 1]})",
                      UNITS[i - 1], SIGMA_DEFAULT[i - 1]) for i in range(1, _N + 1)]
    pars.append(Variable("seed", "noise stream, 0 <= seed < 2^31 (same seed, same numbers)",
                         "1", 1, type="Integer"))
    for i in range(1, N_SLOTS + 1):
        f = f"fault[{i}]"
        pars += [
            Variable(f"{f}.sensor", f"channel hit by fault slot {i}, 1..6; 0 = slot unused",
                     "1", 0, type="Integer", tunable=True),
            Variable(f"{f}.kind", f"kind of fault slot {i}: 1 bias, 2 drift, 3 stuck, 4 gain",
                     "1", BIAS, type="Integer", tunable=True),
            Variable(f"{f}.size", f"size of fault slot {i}: bias (channel unit), drift "
                     "(channel unit per s), gain (relative); unused when stuck", "1", 0.0,
                     tunable=True),
            Variable(f"{f}.t_on", f"start of fault slot {i} (active on t_on <= t < t_off)", "s", 0.0,
                     tunable=True),
            Variable(f"{f}.t_off", f"end of fault slot {i} (default 1e30: never)", "s", T_OFF_NEVER,
                     tunable=True),
        ]
    return pars


def _discrete_states():
    return (vector_variables("sample", _N, "held measurement of channel {i}", "1")
            + vector_variables("active", _N, "held fault truth of channel {i}", "1")
            + vector_variables("rng", 2, "state of component {i} of the noise generator", "1")
            + vector_variables("stuck_value", N_SLOTS, "value held by fault slot {i} when stuck", "1")
            + vector_variables("stuck_armed", N_SLOTS, "fault slot {i} was on at the previous sample",
                               "1"))


def _checks(p, P):
    checks = [
        Check(ca.Function("sample_period", [p], [ca.vertcat(P["Ts"] <= 0, P["Ts"])]),
              "sensors: Ts=%g s must be positive"),
        Check(ca.Function("seed", [p], [ca.vertcat(
            ca.logic_or(ca.logic_or(P["seed"] < 0, P["seed"] >= 2.0**SEED_BITS),
                        ca.floor(P["seed"]) != P["seed"]), P["seed"])]),
            "sensors: seed=%g must be an integer in 0..2147483647"),
    ]
    for i in range(1, _N + 1):
        s = P[f"sigma[{i}]"]
        checks.append(Check(ca.Function(f"sigma_{i}", [p], [ca.vertcat(s < 0, i, s)]),
                            "sensors: sigma[%g]=%g must be >= 0"))
    for i in range(1, N_SLOTS + 1):
        c, k = P[f"fault[{i}].sensor"], P[f"fault[{i}].kind"]
        checks.append(Check(ca.Function(f"fault_{i}_sensor", [p], [ca.vertcat(
            ca.logic_or(c < 0, c > _N), i, c)]),
            "sensors: fault[%g].sensor=%g must be 0 (unused) or a channel 1..6"))
        checks.append(Check(ca.Function(f"fault_{i}_kind", [p], [ca.vertcat(
            ca.logic_and(c >= 1, ca.logic_or(k < BIAS, k > GAIN)), i, k)]),
            "sensors: fault[%g].kind=%g must be 1 (bias), 2 (drift), 3 (stuck) or 4 (gain)"))
    return checks


def _measure(t, z, u, P):
    """The discrete update: next held samples, truth, generator and stuck states."""
    rng = z[2 * _N:2 * _N + 2]
    stuck = z[2 * _N + 2:2 * _N + 2 + N_SLOTS]
    armed = z[2 * _N + 2 + N_SLOTS:2 * _N + 2 + 2 * N_SLOTS]
    noise, s1, s2 = normals(rng[0], rng[1])
    value = [u[c] + P[f"sigma[{c + 1}]"] * noise[c] for c in range(_N)]
    active = [ca.SX(0)] * _N
    stuck_next, armed_next = [], []
    for i in range(N_SLOTS):
        f = f"fault[{i + 1}]"
        sensor, kind, size = P[f + ".sensor"], P[f + ".kind"], P[f + ".size"]
        t_on, t_off = P[f + ".t_on"], P[f + ".t_off"]
        on = ca.logic_and(ca.logic_and(t >= t_on - TIME_TOLERANCE, t < t_off - TIME_TOLERANCE),
                          sensor > 0.5)
        hit = [ca.logic_and(on, ca.fabs(sensor - (c + 1)) < 0.5) for c in range(_N)]
        x = 0
        for c in range(_N):
            x = x + ca.if_else(hit[c], value[c], 0)
        held = ca.if_else(ca.logic_and(on, armed[i] > 0.5), stuck[i], x)
        faulty = ca.if_else(kind == BIAS, x + size,
                 ca.if_else(kind == DRIFT, x + size * (t - t_on),
                 ca.if_else(kind == STUCK, held,
                 ca.if_else(kind == GAIN, x * (1 + size), x))))
        value = [ca.if_else(hit[c], faulty, value[c]) for c in range(_N)]
        active = [ca.logic_or(active[c], hit[c]) for c in range(_N)]
        stuck_next.append(held)
        armed_next.append(on)
    return ca.vertcat(*value, *active, s1, s2, *stuck_next, *armed_next)


def sensors_block() -> Block:
    """Measurement of ``q, q', q''``: sample-and-hold, seeded noise, four fault slots.

    Returns
    -------
    Block
        ``sensors`` with discrete states (see the module docstring for the
        semantics, the noise generator and the fault kinds).
    """
    parameters = _parameters()
    inputs = [Variable(name, f"true {name}", unit) for name, unit in zip(CHANNELS, UNITS)]
    outputs = ([Variable(f"z[{i}]", f"measured {CHANNELS[i - 1]} (sampled, noisy, faulty)",
                         UNITS[i - 1]) for i in range(1, _N + 1)]
               + vector_variables("fault_active", _N, "a fault slot is on for channel {i} "
                                  "(ground truth)", "1", type="Boolean"))
    discrete = _discrete_states()
    t, x, z, u, p = symbols({"z": len(discrete), "u": _N, "p": len(parameters)})
    P = Named(parameters, p)
    s1, s2 = seeded_state(P["seed"])
    z0 = ca.vertcat(ca.SX.zeros(2 * _N), s1, s2, ca.SX.zeros(2 * N_SLOTS))
    functions = make_functions(t, x, z, u, p, y=z[:2 * _N], z_next=_measure(t, z, u, P), z0=z0)
    return Block(name="sensors",
                 description="Sample-and-hold measurement of q, q', q'' with seeded Gaussian noise "
                             "(L'Ecuyer generator in the C code) and four fault slots "
                             "(bias, drift, stuck, gain)",
                 parameters=parameters, inputs=inputs, outputs=outputs,
                 discrete_states=discrete, sample_period="Ts", checks=_checks(p, P), **functions)
