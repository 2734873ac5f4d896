"""fdi_model: analytic-redundancy fault detection and isolation on the CasADi arm model.

docs/blocks.md, *fdi_model*. Same outputs as ``fdi_pca`` (``alarm``, ``sensor``,
``T``, ``T_limit``, ``Q``, ``Q_limit``, ``DF[1..6]``, ``zhat[1..6]``) plus
``faulty[1..6]`` (the set of channels judged faulty), so either drops into the
``fdi`` slot; inputs are the six measured channels ``z`` and the commanded
torque ``tau``. Numbers quoted below are measured with
``python benchmarks/eval_fdi_model.py`` (the issue-9 target table); README.md
has the table.

The observers
-------------
Six extended Kalman filters (:mod:`models.observer`), one per channel ``j``,
on the state ``[q, q', q'', d, delta, b]``: constant-jerk kinematics, the torque
balance ``tau = M(q) q'' + C q' + G - d + b q'`` (the CasADi arm model, the
disturbance ``d`` a state: an unknown constant torque is estimated, not
alarmed) as a pseudo-measurement, and every channel but ``j`` (the
generalized observer scheme). Observer ``j`` also uses its own channel with
its variance inflated by ``1 / own_weight`` (default 0.1, from sample
``anchor_start`` = 50 on): without such an anchor an angle is pinned by the
dynamics only (about 2 s of motion with ``d`` unknown); with it a persistent
fault is still seen for the ten-odd samples the anchor takes to absorb it, by
which time it is excluded (below). Until ``anchor_start`` observer ``j`` is
model-only, so a fault present from the start (the shipped scenarios' q2
bias) is found.

Timing of the inputs (any master)
---------------------------------
- *A sample is processed once.* A Jacobi master (ours, libcosim) reads the
  outputs at ``t_k`` before it sets the inputs of ``t_k``, so the wrapper
  evaluates the update with the previous sample again; a sample equal bit for
  bit to the last one processed changes nothing. The outputs at ``t_k`` then
  hold the verdict on the previous sample: a Jacobi master's one-step latency,
  which :mod:`benchmarks.eval_fdi_model` reports both aligned and as recorded.
- *The torque lag is estimated.* The torque behind a sampled acceleration is
  modelled as ``tau(k) - delta (tau(k) - tau(k-1))``; ``delta`` (samples) is
  a state of every observer (prior ``delay0`` = 0.5 +- ``delay_std0`` = 0.7,
  random walk ``sigma_delay``, clipped to ``[delay_min, delay_max]`` =
  [-0.5, 2]), learnt from sample ``delay_start`` = 20 on (the start-up
  transient's torque steps of 100 N.m would teach it noise; until then its
  uncertainty counts as torque noise). Measured: 0.0 under Gauss-Seidel, 1.0-1.1
  under Jacobi at a 10 ms exchange, 0.2 at 1 ms. One calibration serves all.
- *The first samples may not be the plant's.* A master whose initialization
  does not settle the loop plant -> sensors -> detector delivers a first
  sample off the plant: Ecos settles the initial values in one pass per
  component (on an archive without the initial inputs ``armcosim export``
  now binds, ``fdi_closed_loop``'s detector saw a first acceleration 7000
  noise stds off and alarmed on 67 % of its fault-free samples), fmpy.ssp
  starts every connector at 0. Started from it, the filters learn the error
  into their model unknowns and alarm for the rest of the run. A warm-up
  sample (``n_warmup``) with a channel further than ``reinit_gate`` (50) std
  from every observer's prediction initialises the observers again, from
  that sample. It never fires on our masters' runs (their results are bit
  for bit those without it).
- *Torque steps at sample instants.* A controller fed the sampled ``zhat``
  steps its torque there; each observer allows an acceleration step at the
  instant, from the torque's roughness (``jump_gain``, ``jump_max``) and from a
  large change of the torque over either of the last two intervals
  (``jump_step`` per N.m beyond ``jump_free``), and inflates the torque
  balance's noise by ``tau_timing`` of the roughness (the torque within an
  interval is not the sampled one).

Decision: per channel, two statistics
-------------------------------------
``nu_j = (z_j - zest_j) / (scale_j sqrt(sigma_j^2 + P_jj))`` with ``zest_j``
observer ``j``'s estimate after the torque balance, before any channel of
this sample (a fault appearing now elsewhere cannot disturb it);
``e_j`` its EWMA (``lambda`` = 0.3, inputs clipped to ``clip`` = 8);
``DF_j = max(nu_j^2, e_j^2 / v_j)`` with ``v_j`` the variance of ``e_j``
(the noise share is averaged by the EWMA, the estimation error ``P_jj`` is
not). ``T = max_j DF_j`` against ``T_limit``, the chi-square(1) quantile at
``alpha / 12`` (Bonferroni over 2 tests x 6 channels; ``alpha`` = 2e-4 is the
nominal rate for white Gaussian residuals, ``T_limit`` = 18.5; measured after start-up: 0 to
3.5e-4 per sample on the fault-free laps). ``scale_j`` comes from
:func:`calibrate_fdi_model` (``armcosim fit-fdi``). ``Q = sum_j DF_j``
against the chi-square(6) quantile at ``alpha`` (reported only).

What the outputs report: a detection is reported (``alarm``, ``sensor``,
``faulty[1..6]``, and any accommodation in ``zhat``) once it has lasted
``n_alarm`` = 2 consecutive samples, or at once when ``T`` is beyond
``alarm_now`` = 2 ``T_limit`` (6.1 std; a 10-sigma bias is reported on its
first sample; the largest lone fault-free alarm below had 1.2 ``T_limit``) or
on a frozen or non-finite reading (wrong beyond doubt); it then stays
reported while it lasts. The detector's own rules (the faulty set, the
exclusions, the restarts) act on the detection itself, at once. A lone sample beyond the limit is the residuals' tail far
more often than a fault: on fault-free laps 35 of the 44 alarm runs after the
start-up were single samples (seeds 401-440, 501-540, 601-640, both masters),
and every nominal false alarm of an evaluation set recurs in each of its
fault runs. The price is one sample of delay for faults below ``alarm_now``.

Set-valued isolation (``faulty[1..6]``, ``sensor``)
---------------------------------------------------
Each observer's consistency ``C_j`` (EWMA of its normalised innovation
squares, ``lambda_c``) says whether it can vouch for its verdict
(``C_j <= C_limit`` = 3). A channel *enters* the faulty set when
``DF_j > T_limit`` and its observer is consistent; it *stays* while
``DF_j > T_limit``. The most likely channel (largest ``DF`` among consistent
observers above the limit, else overall) is always in the set when ``T``
exceeds the limit: the detection is the set being non-empty, ``sensor`` that
channel (both reported once the detection has lasted ``n_alarm`` samples,
above). Two simultaneous faults corrupt every observer but none: the first
enters as the most likely, the second a few samples later, once the first
is excluded everywhere and its observer is consistent again. A channel in
the set is replaced in the other observers by its own observer's prior (value
and variance), which never saw its measurements. On entry, if its observer
is consistent the others take over its estimate of the channel (they may have
followed a slow fault, or one present from the start); if not (after the
start-up), it restarts from the others' last estimate (a transient threw it
off). While an alarm names a channel with a consistent observer, every
inconsistent observer restarts from that one.

Faults inside the start-up: until ``anchor_start`` an angle's own observer
knows it from the dynamics alone (q1 to 17-30 noise stds, q2 to 5-6), too loosely to see a
fault begin. Every other observer has used the angle at full weight: an angle
outside the set whose reading lies beyond the limit from *every* other
observer's estimate (before this sample's channels; one that used a faulty
velocity of the joint has integrated it into the angle, the one without it
has not) enters the set, and its own observer restarts its channel from the
others' last estimate, the value before the step (measured: 10-sigma biases
and a gain of 1.2 on z1 or z2 from 0.2 s are isolated on every sample and
forgotten at once; before, found on 0-14 % of the samples, and the alarm then
lasted until ``max_exclusion``). A fault that was never isolated, e.g. one
present from the first sample and learnt by every observer that used it into
its disturbance torques, misleads the bank when it ends: those observers
contradict their channels (innovation averages ``K`` beyond ``K_misled``,
at least two of them) while an observer that never used it agrees with its
channels and with its own reading (``DF`` within 1, outside the set). Every
observer that does not vouch for its channel (``K`` beyond ``K_limit``)
adopts the agreeing observer with the smallest ``K`` (measured: a 10-sigma
bias on z6 from the first sample to 0.4 or 1.05 s left a healthy channel
excluded, and an alarm on 98 % of the rest of the run on average; now none,
seeds 11-13 and 700-709, both timings). Over every channel x {10- and
5-sigma bias, 10 sigma/s drift, stuck, gain 1.2, 1000-sigma bias}
(``python benchmarks/sweep_start_up_faults.py``, seeds 11-13): from 0.2 s,
the alarm after the fault 13.3 -> 5.0 % of the samples (mean of the 36
cases; 7 cases of 36 alarm at all, 12 before), isolation 54.8 -> 64.4 %;
from the first sample (``--onset 0 --ends 0.4,1.05``) 32.4 -> 23.4 %. With the
rules since (re-measured at stop 29, Gauss-Seidel): from 0.2 s 1.7 % (5 cases of 36),
isolation 65.4 %; from the first sample 20.3 % (16 of 36), isolation 38.9 %; at stop 30
from the first sample the z6 drift 21.2 -> 7.7 % (the mirror re-test below, then
``_overfull``); at stop 32 (a reported alarm lasting two samples, ``n_alarm``) from 0.2 s
1.6 % (5 of 36), isolation 64.5 % (Jacobi 1.7 %, 63.7 %).

A derivative's fault seen in its integral: the observer without an angle
integrates a slowly drifting velocity of its joint into its angle (an
acceleration into both), so the healthy angle may look faulty before the
velocity does. When a channel and a derivative of its coordinate (same joint,
higher order) are both in the set and either has just entered, the lower one's
observer adopts the derivative's observer, which never used the derivative: the
lower channel is then tested against an estimate free of the fault, and leaves
unless its residual is large on its own. Not while the lower channel has been
clearly beyond the limit (``strong``): two faults on one joint (z2 + z4
biases) keep their own evidence. When the velocity never entered, or its observer had
by then taken in the integral through the angle's prior, the angle stayed out after the
drift until ``max_exclusion``. The drift's end is then a step back of the velocity's
residual across zero, to the sign of the angle's: a channel in the set that did not
enter on a step (``sharp``) is tested again there, restarted from its measurement in
every observer, and the velocity's step is taken as its own fault's end
(:func:`_derivative_stepped`; measured, held-out set under Jacobi, q2' drift: false
alarms outside the post-fault window 11.8 -> 0 %, post-fault 22.1 -> 7.5 %; on the
tests' 6 s lap, seeds 920-935, 5-20 sigma/s drifts on q1' and q2', both timings: runs
whose alarm outlasts the drift 27 -> 16 of 288, isolation during it unchanged). A rate's
fault too small to step back beyond the noise (a 3-sigma q2' bias integrated into q2) ends
with the rate's residual average settling beyond the limit on the angle's side: the same
re-test (near-threshold biases whose alarm outlasted them 37 -> 28 of 576 runs, rate drifts
47 -> 28 of 576). And the mirror case: an angle's own drift named as its velocity's fault,
whose end steps the angle into the set while the velocity has been in it for longer than the
averages' memory, on the side of the velocity's average: the angle is re-tested at once (it
was kept until ``max_exclusion``; drift sweep 28 -> 26 of 576).

Frozen readings: a channel whose reading repeats its last value exactly at
``n_frozen`` (3) consecutive samples while other channels deliver new ones is
frozen. A stuck sensor holds one noisy reading; a healthy one's noise never
repeats it. A frozen channel is in the set whatever its residual (small while
the motion passes the held value: a stuck velocity used to enter late, named
as its angle first), it is the most likely channel, and neither the end rule
nor ``max_exclusion`` re-tests it while it stays frozen. Accommodation replaces
it without the confirmation wait, ``correction_min``, the rate channels'
steadiness (its correction follows the motion) or another channel of its joint
being out of the set (its own fault is not in doubt), while its observer agrees
with the others and its reconstruction's std is below the correction (it is
expected nearer the truth than the held reading). ``n_frozen`` = 0 switches the rule off: a quantized sensor (an
encoder on a slow joint) repeats healthy readings, and so does noise-free data
where a channel holds still (a constant acceleration).

Readings that are not numbers, and a dead bus: a NaN or infinite reading is
faulty at once (frozen, whatever ``n_frozen``), and stays so for ``n_frozen``
finite readings after it (a sensor that drops out intermittently delivers
healthy-looking readings in between: NaN on every other sample was in the set
on its NaN samples only, 50-64 % of the dropout), its last finite reading stands
in for it inside the detector, and with accommodation zhat never passes it on
(a non-finite torque input is taken as the last finite one). The FMU refuses
non-finite inputs at ``fmi2SetReal`` (an error naming the variable), so this
guards the block's own functions (``run``, a CasADi import). A sample
identical to the last one processed, at its own instant, is that sample seen
again (a master that reads the outputs before it sets the inputs) and changes
nothing. At a later instant it is no new measurement either: a master that
steps the detector over two sample periods holds its inputs over the second,
and so does a dead bus. It is skipped too, and the next sample taken is
predicted over the whole time since the last one (``t_last``); ``repeats``
counts sample periods. Once every reading has repeated for ``n_frozen``
periods the bus is dead: every channel is frozen, every instant is taken, and
zhat is the observers' model-only estimate in full; after the bus comes back
the channels are tested again at once. Measured in the numpy closed loop
(seeds 3, 4): a 100 ms outage costs nothing (0.22-0.23 deg RMS, fault-free
0.23; raw z, the held readings, 0.98-1.01), 200 ms 0.48 deg (raw z diverges),
300 ms 1.2 deg, 500 ms 4.0 deg, 1 s diverges either way: the prediction
drifts. Stepped at 2 Ts the detector takes every other sample (``fdi_model``
with its component at 20 ms: false alarms after start-up 0.64 % Gauss-Seidel,
2.55 % Jacobi; 100 % before). 3 Ts or more is not supported (the torque model
assumes one sample period between samples): under Jacobi it alarms on every
sample, under Gauss-Seidel on 58 % at 3 Ts and 1.9 % at 4 Ts, and from 5 Ts the
held inputs are a dead bus. Step it at ``Ts``.

Recovery (no latching)
----------------------
A channel leaves the set as soon as its ``DF`` falls below the limit (the
clipped EWMA forgets a large fault in 4-5 samples). When its residual, above
twice the limit at the last sample, falls at once below ``end_ratio`` (0.3)
of it, the fault has switched off: the EWMA restarts and its observer
restarts its channel from the measurement, whatever error its model-only
estimate carried. (0.25 until stop 30: with the joint's other channel out too, an
angle's estimate is the dynamics' alone, and at the end of two 10-sigma biases on
q2 and q2' both residuals fell to 25.4 and 25.7 % of themselves, the pair's alarm
ending 270 ms later; at 0.3 140 ms. Measured with ``--set fdi.end_ratio=0.3`` on
the tuning, held-out and two fresh sets of ``benchmarks/eval_fdi_model.py``: only
pairs changed, each ending as early or earlier, and one gain fault, held-out
Jacobi z1 detection 99.49 -> 99.13 %; the drift and near-threshold sweeps line for
line.) So does a residual that jumps across zero by more than
1.73 limits (``3 T_limit`` in squares): the end of a drift, whose residual had
grown only partly beyond the limit before it (the observer followed the rest),
and which ended with a jump back that the first rule does not see (measured,
``benchmarks/eval_fdi_model.py``: a q1 drift under Jacobi on the held-out set
kept its alarm for the rest of the lap in one seed, 6.6 % false alarms outside
the post-fault window, now 0; failed checks 12 -> 10; every post-fault figure
equal or lower). A channel whose fault did not end with a step (it was
excluded in place of another, faulty, channel whose effect its observer
integrated) would stay out: after ``max_exclusion`` (150) samples in the set
its observer trusts the measurement again, so no exclusion outlives 1.5 s
without fresh evidence (the price: a constant fault lasting longer is
forgotten then). Measured: the alarm ends 0-50 ms after ``t_off`` for 10
sigma faults on every channel in the open loop.

Accommodation (``zhat``)
------------------------
``accommodate`` (Boolean, tunable, default true; false: ``zhat = z`` exactly).
Channel ``j`` is corrected only if it has been in the faulty set for
``n_confirm`` (3) samples with the set unchanged as long and a consistent
observer (``confirm_now`` = 30 std waives the wait for a clear step), at most
two channels are in the set and no other channel of the same joint (with an
angle and its velocity both out, which of them is faulty is what is in doubt,
and the angle is known from the dynamics only), its reconstruction is precise
(std within ``reconstruction_sd_max`` = 5 noise stds; for an angle out since
the start-up also within ``precision_ratio`` = 0.2 of the correction, so a
large fault present from the start is replaced), and the correction ``zest_j -
z_j`` is at least ``correction_min`` (50) noise std (a smaller fault costs
the controller little, a wrong reconstruction much; kept down to half of it
once applied). A rate channel's reconstruction may be wider than
``reconstruction_sd_max`` while its std is within ``precision_ratio_rate``
(0.2) of the correction and the correction holds still, within ``steady_max``
(10) noise stds from one sample to the next: an offset such as a bias, not a
stuck sensor, whose correction follows the motion (without it the paper's 0.5
rad/s bias on q2' in ``fdi_closed_loop`` was isolated on every sample but
never replaced: q2 RMS after 1 s 1.26 deg, now 0.20; the closed-loop
evaluation, ``--full`` on both sets, fails no check it did not fail before).
It stays trusted while the set is unchanged and its observer agrees with the
other channels (``C_j <= C_trust`` = 10, ``K_j <= K_trust``
= 25). The correction is bounded by ``correction_max`` noise std (default
1e4: the safety rule is the agreement, not the size: a stuck angle's error
grows as the arm moves), grows by at most ``correction_rate`` noise std per
sample, and is dropped at once when the trust goes.

Model unknowns and self-repair
------------------------------
Besides ``d`` each observer carries a viscous coefficient per joint (``b q'``
in the torque balance, prior ``b_std0`` = 0.5 N.m.s/rad): joint friction the
model lacks, or the torque read a few ms after the acceleration was sampled
(a Jacobi master exchanging faster than the sample rate, ``fdi_closed_loop``):
without it that loop alarms on 74 % of its fault-free samples, with 0.5 on
0.2 %; a wider prior lets the observer without an angle trade the angle for
the torque (a from-start q2 bias then tracked to 1.9 deg instead of 0.6). An
observer grossly inconsistent (``C_j > C_reopen`` = 100) that no consistent
observer restarts reopens its disturbances to their prior (its gated
innovations could not unlearn them otherwise), and an observer that takes
another's state restarts the EWMA of its channel's residual.

Known limits (measured, see benchmarks/eval_fdi_model.py)
---------------------------------------------------------
- A position drift (10 sigma/s) and a velocity bias are kinematically the same
  for a few hundred ms (both say the integral of ``q'`` does not match ``q``),
  and so are a velocity drift and an acceleration bias; only gravity and the
  torque balance tell them apart. Drifts are isolated late (visible-sample
  isolation 86-90 % on the worst channel, detection of z1 drifts 91-95 %), and
  in a few seeds the wrong channel's exclusion outlasts the fault (docs/FDI.md,
  *fdi_model against issue #9's targets*).
- An undetected near-threshold bias on an acceleration channel is integrated
  by the observer without the velocity of that joint; the velocity can then be
  excluded instead and the error spreads. An acceleration named the most likely
  channel on the other observers' evidence now stays in the set, and is a candidate
  on that evidence alone (:func:`_isolate`): on q2'' the alarm outlasts a 4-sigma
  bias in 1 of 16 seeds (8 before), a 5-sigma one in 1 (4), a 3-sigma one in 0 (11);
  a 3-sigma q2' bias in 4 (7 before its end re-tested the angle, see "A derivative's
  fault seen in its integral": integrated into q2, which is then named, and learnt
  partly before it ends); strict xfail in the tests, figures from ``python
  benchmarks/sweep_near_threshold_biases.py``.
- q2 and q2' faulty at once leave q2 pinned by the dynamics only: its estimate
  is the integral of the velocity's, which wanders by a few noise stds per
  second. A clear fault on a channel whose next derivative is in the set too
  therefore stays in the set (its residual fading is no sign of recovery) until
  its step back or a re-test; before, the angle left the set mid-fault, was
  learnt, and its fault's end was named as a new fault for ``max_exclusion``
  (measured on a 6 s lap, 10-sigma biases on q2 and q2' for 1.5 s from 2.5 s,
  seeds 920-927: 5 of 8 alarms outlasted the fault, none now).
- In the closed loop on ``zhat`` (controller steps at every sample) velocity
  faults of 10 sigma are near the noise of what the observer without that
  velocity knows; they are detected late or named as the position, and are not
  corrected (two channels of the joint in doubt). A stuck velocity, which
  destabilises that loop on raw z, is replaced (frozen readings, above); a
  velocity stuck with noise still on it would not be.
- A first sample off the plant by less than ``reinit_gate`` std of the
  observers' prediction is learnt, not forgotten: the angles are predicted
  to within a few noise stds, so an angle error is caught, but a velocity or
  acceleration at the first sample is predicted only within the acceleration
  step allowed then (``jump_max``). Measured on the test lap: dq1 = 0 at the
  first sample (126 noise stds off) alarms on 18 % of the remaining samples,
  dq2 + 2 rad/s on 72 %, q2'' + 400 rad/s2 on 14 %. A gross fault held from the
  first sample through the start-up is learnt the same way: z4 or z6 at 1e3 to
  1e306 (times 1 + t) for the first 0.4 or 1.05 s keeps the alarm on for the
  rest of the run, z1 on 22-100 % of it; the same values after the start-up are
  isolated and forgotten.
- A fault present from the first sample that ends inside the start-up looks
  like one starting then: nothing tells which of the two levels is the
  plant's. On an angle (10 sigma, z1 or z2, from the first sample to 0.4 or
  1.05 s) the channel then stays in the set until ``max_exclusion``: an alarm
  on 59 % of the rest of the test lap (37-39 % before the step rule, which
  takes the end for an onset). Other faults present from the first sample
  that still latch in some seeds (``python benchmarks/sweep_start_up_faults.py
  --onset 0 --ends 0.4,1.05``, seeds 11-13, share of the rest of the lap, both
  timings alike): a 5-sigma bias on z1, z2 or z6 (28-47 %), a 10 sigma/s drift on z1
  or z6 (21-23 %), a gain of 1.2 on z1 (61 %), a stuck z1 (8.5 %), a 10-sigma bias on
  z5 (6 %), a 5-sigma one on z4 (2 %).
- Under a Jacobi master with the sampled blocks exchanging faster than they
  sample (``fdi_closed_loop``, 1 ms), the wrapper shows one sample at the
  instant (from the inputs held since the last step) and commits another (from
  the inputs set after the read); the detector's outputs at the sample
  instants are then from the stale inputs (docs/NOTES.md).

Discrete state (all of it held between samples): a sample counter, the last
sample, each observer's state and covariance, the EWMAs, last residuals,
corrections, estimates, decision functions, consistencies, the last two
torques and their roughness, the faulty set, its run lengths and trust, and
the test outputs. Outputs at a sample instant read the *updated* state (see
:mod:`models.block`); alarms are suppressed for the first ``n_warmup``
samples.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from models import arm, observer
from models.block import Block, Check, Named, Variable, make_functions, symbols, vector_variables
from models.channels import CHANNELS, JOINT, ORDER, SAMPLE_PERIOD, SIGMA_DEFAULT, UNITS

NZ = observer.NZ
NX = observer.NX_FULL
#: Innovations whose averages tell an observer's consistency: two torque balances, six channels.
NG = 2 + NZ


class CalibrationError(ValueError):
    """Fault-free records unusable for calibrating fdi_model."""


def _parameters():
    return ([Variable("m1", "model: point mass at the tip of link 1", "kg", arm.NOMINAL["m1"]),
             Variable("m2", "model: point mass at the tip of link 2", "kg", arm.NOMINAL["m2"]),
             Variable("l1", "model: length of link 1", "m", arm.NOMINAL["l1"]),
             Variable("l2", "model: length of link 2", "m", arm.NOMINAL["l2"]),
             Variable("g", "model: gravitational acceleration", "m/s2", arm.NOMINAL["g"]),
             Variable("Ts", "sample period of the detector", "s", SAMPLE_PERIOD)]
            + [Variable(f"sigma[{i + 1}]", f"noise std of channel {i + 1} ({CHANNELS[i]})",
                        UNITS[i], SIGMA_DEFAULT[i], tunable=True) for i in range(NZ)]
            + [Variable("sigma_tau", "std of the torque-balance pseudo-measurement "
                        "(sampled command vs. torque the plant saw)", "N.m", 0.05, tunable=True),
               Variable("tau_timing", "share of the sampled torque's roughness (rms second "
                        "difference) by which the torque behind a sampled acceleration may differ "
                        "from the torque balance's (a controller fed sampled measurements ramps "
                        "its torque between samples: 1 ms of 10 off is a tenth of a step)", "1",
                        0.1, tunable=True),
               Variable("delay0", "prior mean of the lag of the torque input behind the "
                        "measured accelerations, in samples (0: same instant, Gauss-Seidel; 1: one "
                        "sample, a Jacobi master at the sample rate)", "1", 0.5),
               Variable("delay_std0", "prior std of the torque lag", "1", 0.7),
               Variable("delay_start", "samples before the torque lag is learnt (the start-up "
                        "transient; until then its uncertainty counts as torque noise)", "1", 20,
                        "Integer", tunable=True),
               Variable("sigma_delay", "process noise: torque lag random walk per sample", "1",
                        0.002, tunable=True),
               Variable("delay_min", "lower bound of the estimated torque lag", "1", -0.5,
                        tunable=True),
               Variable("delay_max", "upper bound of the estimated torque lag", "1", 2.0,
                        tunable=True),
               Variable("sigma_jerk", "process noise: std of the joint jerk", "rad/s3", 1000.0,
                        tunable=True),
               Variable("sigma_jump", "process noise: std of the acceleration step at each "
                        "sample instant (a controller fed sampled measurements steps its torque "
                        "there)", "rad/s2", 0.0, tunable=True),
               Variable("jump_gain", "acceleration step std per N.m of the rms second "
                        "difference of the sampled torque (adds to sigma_jump)", "1/kg.m2",
                        10.0, tunable=True),
               Variable("jump_max", "upper bound of the acceleration step std", "rad/s2", 10.0,
                        tunable=True),
               Variable("jump_step", "acceleration step std per N.m of the sampled torque's "
                        "change over the last interval beyond jump_free (about the largest "
                        "eigenvalue of M^-1)", "1/kg.m2", 4.0, tunable=True),
               Variable("jump_free", "torque change over one interval below which it is taken "
                        "as smooth (no step)", "N.m", 1.0, tunable=True),
               Variable("lambda_rough", "EWMA weight of the newest sample in the torque "
                        "roughness", "1", 0.2, tunable=True),
               Variable("sigma_d", "process noise: disturbance random walk per sample", "N.m",
                        1e-3, tunable=True),
               Variable("d_std0", "prior std of the unknown disturbance torque", "N.m", 5.0),
               Variable("b_std0", "prior std of the unknown viscous torque coefficient of each joint "
                        "(friction, or the torque read a few ms after the acceleration was sampled "
                        "while a controller on held measurements ramps it)", "N.m.s/rad", 0.5),
               Variable("sigma_b", "process noise: viscous coefficient random walk per sample",
                        "N.m.s/rad", 1e-3, tunable=True),
               Variable("d_release", "std added to the disturbance estimates when the set of "
                        "excluded channels changes", "N.m", 0.0, tunable=True),
               Variable("init_factor", "prior std of channel j's initial value in observer j, "
                        "in noise stds of channel j", "1", 30.0),
               Variable("own_weight", "observer j uses its own channel j, while j is not in "
                        "the faulty set, with its noise variance divided by this (0: never, the "
                        "plain generalized observer scheme; 1: as any other channel)", "1", 0.1,
                        tunable=True),
               Variable("anchor_gate", "observer j uses its own channel (own_weight) only at samples "
                        "whose normalised residual nu_j is within this many std", "1", 3.0,
                        tunable=True),
               Variable("anchor_start", "samples before observer j starts using its own "
                        "channel (own_weight): until then it is found from the model alone",
                        "1", 50, "Integer", tunable=True),
               Variable("gate", "innovation gate: a value further than this many std from an "
                        "observer's prediction is down-weighted to this distance", "1", 4.0,
                        tunable=True),
               Variable("alpha", "nominal false-alarm probability per sample of the detection test "
                        "(for white Gaussian residuals)", "1", 2e-4, tunable=True),
               Variable("lambda", "EWMA weight of the newest normalised residual (1: none)",
                        "1", 0.3, tunable=True),
               Variable("clip", "normalised residuals enter the EWMA clipped to this many std "
                        "(bounds its memory of a large fault)", "1", 8.0, tunable=True),
               Variable("end_ratio", "a channel judged faulty whose normalised residual (above "
                        "twice the limit at the last sample) falls at once below this share of it is "
                        "taken as recovered: its EWMA restarts, and its observer restarts its "
                        "channel from the measurement", "1", 0.3, tunable=True),
               Variable("max_exclusion", "samples after which a channel in the faulty set is "
                        "re-tested: its observer restarts from its measurement (a constant fault "
                        "longer than this is forgotten; an exclusion that outlived its cause ends)",
                        "1", 150, "Integer", tunable=True),
               Variable("retest", "as max_exclusion, for a channel whose residual has not been "
                        "beyond twice the limit (in std) since it entered the set", "1", 150,
                        "Integer", tunable=True),
               Variable("n_frozen", "a channel whose reading repeats exactly over this many "
                        "consecutive sample periods is frozen: judged faulty, whatever its "
                        "residual; every channel frozen is a dead bus (0: never; a quantized "
                        "sensor, or noise-free data, repeats healthy readings)", "1", 3, "Integer",
                        tunable=True),
               Variable("overfull_hold", "samples a faulty set of more than two channels may stay "
                        "unchanged before its exclusions are re-tested (its clear faults only when "
                        "every channel of it is one)", "1", 1, "Integer",
                        tunable=True),
               Variable("lambda_c", "EWMA weight of the newest sample in the observers' "
                        "consistency C", "1", 0.2, tunable=True),
               Variable("C_limit", "an observer with consistency C above this does not vouch "
                        "for its channel: it is not isolated on its own evidence, and its "
                        "reconstruction is not used", "1", 3.0, tunable=True),
               Variable("C_reopen", "an observer with consistency C above this that no consistent "
                        "observer restarts has its disturbance torques reopened "
                        "(their prior uncertainty added)", "1", 100.0, tunable=True),
               Variable("lambda_g", "EWMA weight of the newest sample in the averages of each "
                        "observer's normalised innovations (K_limit, K_adopt)", "1", 0.1,
                        tunable=True),
               Variable("K_limit", "an observer whose EWMA of the normalised innovations of "
                        "one of its channels (weight lambda_c), squared and divided by its variance, "
                        "exceeds this does not vouch for its channel (a slow fault on a channel it uses)",
                        "1", 9.0, tunable=True),
               Variable("T_candidate", "a channel whose decision function exceeds this may be named "
                        "the most likely faulty one (when there is an alarm)", "1", 4.0, tunable=True),
               Variable("stay_ratio", "a channel in the faulty set stays while its decision "
                        "function exceeds this share of T_limit", "1", 0.3, tunable=True),
               Variable("K_adopt", "a channel entering the faulty set hands its observer's state to "
                        "the others only if each of them has an innovation average (as for K_limit) "
                        "larger than its own by at least this: they all show its fault", "1", 2.0, tunable=True),
               Variable("K_misled", "once at least two observers' innovation averages (as for "
                        "K_limit) exceed this, every observer beyond K_limit adopts the state of "
                        "the consistent observer, outside the faulty set and agreeing with its own "
                        "reading, with the smallest average (K_adopt below its own): they followed "
                        "a fault that was never isolated and has ended (0: never)",
                        "1", 25.0, tunable=True),
               Variable("K_trust", "a trusted reconstruction is dropped (zhat falls back to z) "
                        "when its observer's innovation average K exceeds this (it no longer agrees "
                        "with the other channels)", "1", 25.0, tunable=True),
               Variable("reconstruction_sd_max", "a channel is replaced only while its "
                        "reconstruction's std is within this many noise stds of the channel", "1",
                        5.0, tunable=True),
               Variable("precision_ratio", "... or, for an angle channel in the faulty set since the "
                        "start-up (anchor_start), while its std is within this share of the "
                        "correction", "1", 0.2, tunable=True),
               Variable("precision_ratio_rate", "... or, for a rate channel (velocity, "
                        "acceleration) whose correction is steady (steady_max), while its std is "
                        "within this share of the correction (0: never)", "1", 0.2, tunable=True),
               Variable("steady_max", "a rate channel's correction is steady while it changes by "
                        "at most this many noise stds from one sample to the next (an offset, not "
                        "a stuck sensor)", "1", 10.0, tunable=True),
               Variable("C_trust", "a trusted reconstruction is dropped (zhat falls back to z) "
                        "when its observer's consistency C exceeds this", "1", 10.0, tunable=True),
               Variable("n_warmup", "samples at the start with alarms suppressed", "1", 10,
                        "Integer"),
               Variable("reinit_gate", "a warm-up sample (n_warmup) with a channel further than "
                        "this many std from every observer's prediction initialises the "
                        "observers again (the importer's initialization did not settle the loop)",
                        "1", 50.0),
               Variable("accommodate", "replace channels judged faulty in zhat by their "
                        "reconstruction (false: zhat = z exactly)", "1", 1, "Boolean",
                        tunable=True),
               Variable("n_alarm", "a fault is reported (alarm, sensor, faulty, zhat) once it has "
                        "been detected on this many consecutive samples (1: at once; a lone sample "
                        "beyond the limit is the residuals' tail far more often than a fault), or at "
                        "once beyond alarm_now or on a frozen or non-finite reading", "1", 2,
                        "Integer", tunable=True),
               Variable("alarm_now", "a detection with T beyond this many times T_limit is "
                        "reported at once (n_alarm waived)", "1", 2.0, tunable=True),
               Variable("n_confirm", "a channel is replaced in zhat only after this many "
                        "consecutive samples in the faulty set, with the set unchanged as long",
                        "1", 3, "Integer", tunable=True),
               Variable("trust_window", "a channel's correction starts at most this many samples "
                        "after it entered the faulty set", "1", 20, "Integer",
                        tunable=True),
               Variable("confirm_now", "a channel whose normalised residual is beyond this many std "
                        "is replaced from its first sample in the faulty set (n_confirm waived)",
                        "1", 30.0, tunable=True),
               Variable("correction_max", "optional bound of the accommodation correction "
                        "|zhat_j - z_j|, in noise stds of channel j (not the safety rule: see "
                        "reconstruction_sd_max, K_trust, C_trust)", "1", 1e4, tunable=True),
               Variable("correction_min", "smallest accommodation correction applied, in noise "
                        "stds of the channel (a smaller fault is left in zhat: it costs the "
                        "controller little, a wrong reconstruction much); kept down to half of it "
                        "once applied", "1", 50.0, tunable=True),
               Variable("correction_fade", "factor per sample by which a correction fades when "
                        "its trust goes while the channel is still judged faulty (0: dropped at "
                        "once)", "1", 0.8, tunable=True),
               Variable("correction_rate", "largest growth of the accommodation correction per "
                        "sample, in noise stds of the channel (a clamp on its growth; it is dropped "
                        "at once)", "1", 1000.0, tunable=True)]
            + [Variable(f"scale[{i + 1}]", f"calibrated std of the normalised residual of "
                        f"channel {i + 1} on fault-free data", "1", 1.0, tunable=True)
               for i in range(NZ)]
            + [Variable(f"scale_e[{i + 1}]", f"calibrated std of the normalised EWMA of channel "
                        f"{i + 1}'s residual on fault-free data", "1", 1.0, tunable=True)
               for i in range(NZ)])


def _discrete_states():
    states = [Variable("k", "samples processed so far", "1")]
    states += [Variable("t_last", "sample instant of the last processed sample", "s")]
    states += vector_variables("z_last", NZ, "channel {i} of the last processed sample")
    for j in range(1, NZ + 1):
        states += vector_variables(f"obs[{j}].x", NX, f"observer {j} (without channel {j}): "
                                   "state {i} of [q, dq, ddq, d, delay, b]")
        states += [Variable(f"obs[{j}].P[{r},{c}]", f"observer {j}: covariance entry ({r},{c})")
                   for c in range(1, NX + 1) for r in range(1, NX + 1)]
    states += vector_variables("e", NZ, "EWMA of the normalised residual of channel {i}")
    states += vector_variables("r", NZ, "residual of channel {i} in its noise stds")
    states += vector_variables("nu", NZ, "normalised residual of channel {i} (not clipped)")
    states += vector_variables("ze", NZ, "normalised EWMA of the residual of channel {i}")
    states += [Variable(f"g[{j},{i}]", f"observer {j}: EWMA of the normalised innovation of "
                        + (f"torque balance {i}" if i <= 2 else f"channel {i - 2}"))
               for j in range(1, NZ + 1) for i in range(1, NG + 1)]
    states += vector_variables("correction_prev", NZ, "accommodation correction of channel {i} "
                               "decided one sample before", "1")
    states += vector_variables("correction", NZ, "accommodation correction applied to channel {i}",
                               "1")
    states += vector_variables("zest", NZ, "channel {i} estimated by the observer without it")
    states += vector_variables("DF", NZ, "decision function of channel {i}")
    states += vector_variables("C", NZ, "EWMA of observer {i}'s normalised innovation squares "
                               "per measurement (consistency, 1 on nominal data)")
    states += vector_variables("tau_prev", 2, "commanded torque of joint {i} at the last sample",
                               "N.m")
    states += vector_variables("tau_prev2", 2, "commanded torque of joint {i} two samples back",
                               "N.m")
    states += vector_variables("roughness", 2, "EWMA of the squared second difference of the "
                               "sampled torque of joint {i}", "N.m")
    states += vector_variables("faulty", NZ, "channel {i} is in the faulty set")
    states += vector_variables("run", NZ, "consecutive samples channel {i} has been in the "
                               "faulty set")
    states += vector_variables("peak", NZ, "largest |normalised residual| of channel {i} since "
                               "it entered the faulty set")
    states += vector_variables("sharp", NZ, "channel {i} entered the faulty set on a step (its "
                               "squared residual beyond twice the limit at once)")
    states += vector_variables("trusted", NZ, "observer {i}'s reconstruction may replace channel "
                               "{i} (before the accommodate switch and the bound)")
    states += vector_variables("repeats", NZ, "sample periods over which channel {i}'s reading "
                               "has repeated the last one exactly")
    states += vector_variables("unreliable", NZ, "samples channel {i} stays faulty after its last "
                               "reading that was not a finite number")
    states += [Variable("stable", "samples since the faulty set last changed"),
               Variable("T", "detection statistic"), Variable("Q", "sum of decision functions"),
               Variable("alarm", "fault detected"), Variable("sensor", "isolated channel, 0 = none"),
               Variable("alarm_run", "consecutive samples with a fault detected"),
               Variable("reported", "the detected fault is reported on the outputs (n_alarm, alarm_now)")]
    return states


def _outputs():
    return ([Variable("alarm", "a sensor fault is detected (and has lasted n_alarm samples, or is "
                      "beyond alarm_now)", type="Boolean"),
             Variable("sensor", "most likely faulty channel (1..6), 0 = none", type="Integer"),
             Variable("T", "detection statistic max_j DF_j"),
             Variable("T_limit", "limit of T: chi-square(1) quantile at alpha/12"),
             Variable("Q", "sum of the decision functions"),
             Variable("Q_limit", "limit of Q: chi-square(6) quantile at alpha (Wilson-Hilferty)")]
            + vector_variables("DF", NZ, "decision function of channel {i}")
            + [Variable(f"zhat[{i + 1}]", f"accommodated measurement of channel {i + 1}", UNITS[i])
               for i in range(NZ)]
            + vector_variables("faulty", NZ, "channel {i} is currently judged faulty",
                               type="Boolean"))


def _inputs():
    return ([Variable(f"z[{i + 1}]", f"measured {CHANNELS[i]}", UNITS[i]) for i in range(NZ)]
            + vector_variables("tau", 2, "commanded torque at joint {i}", "N.m"))


def limits(alpha):
    """``(T_limit, Q_limit)`` for a per-sample false-alarm level ``alpha`` (SX or float).

    ``T_limit`` is the chi-square(1) quantile at ``alpha / 12`` (Bonferroni over
    two tests, the sample alone and the EWMA, on each of the six channels);
    ``Q_limit`` the chi-square(6) quantile at ``alpha`` by the Wilson-Hilferty
    approximation.
    """
    numeric = not isinstance(alpha, (ca.SX, ca.MX))
    t = 2 * erfinv(1 - alpha / (2 * NZ)) ** 2
    zq = math.sqrt(2) * erfinv(1 - 2 * alpha)
    k = NZ
    q = k * (1 - 2 / (9 * k) + zq * math.sqrt(2 / (9 * k))) ** 3
    return (float(t), float(q)) if numeric else (t, q)


def erfinv(y):
    """Inverse error function from elementary operations (C99 ``erf``, ``log``, ``exp``).

    C has no ``erfinv`` and CasADi's would not compile in the FMU: Giles'
    (2010) single-precision polynomials, then two Newton steps on ``erf``,
    good to double precision for ``|y| < 1``. Works on floats and SX.
    """
    y = ca.SX(y) if not isinstance(y, (ca.SX, ca.MX)) else y
    w = -ca.log((1 - y) * (1 + y))
    wc = w - 2.5
    pc = 2.81022636e-08
    for c in (3.43273939e-07, -3.5233877e-06, -4.39150654e-06, 0.00021858087,
              -0.00125372503, -0.00417768164, 0.246640727, 1.50140941):
        pc = c + pc * wc
    wt = ca.sqrt(w) - 3
    pt = -0.000200214257
    for c in (0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773,
              -0.0076224613, 0.00943887047, 1.00167406, 2.83297682):
        pt = c + pt * wt
    x = ca.if_else(w < 5, pc, pt) * y
    for _ in range(2):
        x = x - (ca.erf(x) - y) / (2 / math.sqrt(math.pi) * ca.exp(-x**2))
    if isinstance(x, ca.SX) and x.is_constant():
        return float(ca.DM(x))
    return x


def _finite(v):
    """1 where ``v`` is a finite number, 0 where it is NaN or infinite."""
    return ca.fabs(v) < ca.inf


def _select(w, a, b):
    """``a`` where ``w`` is 1, ``b`` where it is 0, as arithmetic (exact for finite values):
    a branch-free select, which keeps the generated C (and its compile time) small."""
    return w * a + (1 - w) * b


def _robust_variance(innovation, prior_var, r, gate):
    """Measurement variance with Huber-type down-weighting beyond ``gate`` std.

    Within the gate the variance is ``r``; beyond it, the innovation variance
    is inflated to ``innovation^2 / gate^2``, so a wild value pulls the
    estimate by at most ``gate`` innovation std (a hard skip instead lets a
    filter that is itself off reject every channel in turn and diverge).
    """
    s = prior_var + r
    return ca.fmax(s, innovation**2 / gate**2) - prior_var


def _initial(j, zin, par):
    """Initial state and covariance of the observer without channel ``j`` (0-based), from the
    sample ``zin``."""
    x0 = ca.vertcat(zin, 0, 0, par["delay0"], 0, 0)
    # observer j starts from z_j too, but does not trust it: z_j may already be faulty
    p0 = [par["sigma"][c] * (par["init_factor"] if c == j else 1) for c in range(NZ)]
    P0 = ca.diag(ca.vertcat(*[v**2 for v in p0], par["d_std0"] ** 2, par["d_std0"] ** 2,
                            par["delay_std0"] ** 2, par["b_std0"] ** 2, par["b_std0"] ** 2))
    return x0, P0


def _predict(x, P, jump, par):
    """The observer's time update over the time since the last processed sample
    (``par["elapsed"]`` sample periods, 1 unless a sample instant passed without one).

    ``jump`` (2): std of the acceleration step at the last sample instant.
    """
    n = par["elapsed"]
    root = ca.sqrt(n)          # (the random walks' std grows with the root of the time)
    return observer.predict(x, P, n * par["Ts"], par["sigma_jerk"], root * par["sigma_d"], jump,
                            root * par["sigma_delay"], root * par["sigma_b"])


def _implausible(predicted, zin, gate, par):
    """1 when some channel of the sample lies further than ``gate`` std from the prediction
    ``predicted[j]`` of every observer ``j`` that uses it, else 0."""
    worst = []
    for c in range(NZ):
        dist = [ca.fabs(zin[c] - xp[c]) / ca.sqrt(Pp[c, c] + par["sigma"][c] ** 2)
                for j, (xp, Pp) in enumerate(predicted) if j != c]
        worst.append(ca.mmin(ca.vertcat(*dist)))
    return ca.mmax(ca.vertcat(*worst)) > gate


def _innovations(j, x, P, zin, tau, dtau, excluded, par):
    """Torque balance of observer ``j`` (0-based) and its view of this sample's channels.

    The torque-balance update; then, against that estimate and before any
    channel of this sample is used, the residual of channel ``j`` with its
    variance ``P_jj`` and the mean normalised innovation square over the
    torque balance and the channels the observer uses (every one but ``j``
    and those in the faulty set ``excluded`` of the last sample): the
    observer's consistency, about 1 when its model and its channels agree, and
    large for every observer that uses a channel whose fault appears now.
    Returns ``(x, P, residual, variance, nis, innovations)``, the last the
    normalised innovations of the two torque balances and of each channel (0
    where not used).
    """
    nis, used, innov = [], [], []

    def robust(nu, pv, r):
        nis.append(nu**2 / (pv + r))
        used.append(1)
        innov.append(nu / ca.sqrt(pv + r))
        return _robust_variance(nu, pv, r, par["gate"])

    x, P = observer.torque_update(x, P, tau, dtau, par["sigma_tau_eff"], par["model"], robust,
                                  learn_delay=par["learn_delay"])
    for c in range(NZ):
        w = 0 if c == j else 1 - excluded[c]
        v = w * (zin[c] - x[c]) / ca.sqrt(P[c, c] + par["sigma"][c] ** 2)
        innov.append(v)
        if c != j:
            nis.append(v**2)
            used.append(w)
    return x, P, zin[j] - x[j], P[j, j], sum(nis) / sum(used), innov


def _channel_updates(j, x, P, first, zin, excluded, anchor, par):
    """Measurement updates of observer ``j`` (0-based) with this sample's channels.

    Every channel but ``j`` and those in the faulty set ``excluded`` (0/1 per
    channel, decided on this sample's residuals, so a channel found faulty
    now is not used now): an observer uses no channel currently judged faulty,
    and with two faulty channels none is fed either; then channel ``j``
    itself with its variance inflated by ``1 / anchor`` (0: not used), unless
    it is in the faulty set. Returns the posterior, the torque lag clipped to
    its bounds.
    """
    def channel(x, P, c, r0, w):
        innovation = zin[c] - x[c]
        h = ca.SX.zeros(1, NX)
        h[c] = 1
        r = _robust_variance(innovation, P[c, c], r0, par["gate"])
        return observer.scalar_update(x, P, innovation, h, r, w)

    for c in range(NZ):
        if c != j:
            x, P = channel(x, P, c, par["sigma"][c] ** 2, (1 - excluded[c]) * (1 - first))
    x, P = channel(x, P, j, par["sigma"][j] ** 2 / ca.fmax(anchor, 1e-12),
                   (1 - excluded[j]) * (1 - first) * (anchor > 0))
    i = observer.DELAY_INDEX
    x[i] = ca.fmin(ca.fmax(x[i], par["delay_min"]), par["delay_max"])
    return x, P


def _restart_channel(j, x, P, zj, r, when):
    """Restart observer ``j``'s own channel from its measurement ``zj`` (variance ``r``),
    its correlations with the other states dropped, when ``when``."""
    x = ca.SX(x)
    P = ca.SX(P)
    x[j] = _select(when, zj, x[j])
    for i in range(NX):
        v = _select(when, r if i == j else 0, P[j, i])
        P[j, i] = v
        P[i, j] = v
    return x, P


def _others_prior(priors, c):
    """The mean of every other observer's prior estimate of channel ``c``: the channel's last
    value that passed their tests (what :func:`_hand_over` gives its own observer)."""
    return sum(priors[j][0][c] for j in range(NZ) if j != c) / (NZ - 1)


def _hand_over(post, priors, entered):
    """Observer ``c``'s estimate of its own channel when ``c`` has just entered the faulty set.

    After the start-up every channel outside the faulty set has been used by
    every observer but its own, so their priors of its state (from before
    this sample's measurements) hold the last values that passed every test:
    the channel's own observer, which from now on tracks it without its
    measurement, restarts its state from their mean (with their mean posterior
    variance). A
    fault then shows as its full size against the value just before it, and
    an exclusion that a transient caused ends as soon as the measurement is
    back in line, whatever the own observer had drifted to.
    """
    out = []
    for c, (xc, Pc) in enumerate(post):
        others = [j for j in range(NZ) if j != c]
        mean = _others_prior(priors, c)
        # (the priors' variance carries the whole jerk allowance of a sample; the precision
        # the others had is their posterior one)
        var = sum(post[j][1][c, c] for j in others) / len(others)
        out.append(_restart_channel(c, xc, Pc, mean, var, entered[c]))
    return out


def _innovation_peak(g, lc):
    """``K``: the largest squared EWMA (weight ``lc``) of an observer's normalised innovations
    ``g``, in units of its noise-only variance ``lc / (2 - lc)``."""
    return ca.mmax(ca.vertcat(*[v**2 for v in g])) * (2 - lc) / lc


def _clearly_cleanest(K_prev, c, margin):
    """Whether observer ``c``'s innovation peak ``K`` is below every other observer's by
    ``margin`` (it alone shows no sign of a fault on the channels it uses)."""
    return ca.mmin(ca.vertcat(*[K_prev[j] for j in range(NZ) if j != c])) - K_prev[c] >= margin


def _sources(faulty, excluded, run, consistent, persistent, cleanest, P_):
    """Channels whose observer every other observer adopts now (:func:`_adopt`).

    A channel that has just entered the faulty set (its first ``n_confirm`` samples) with a
    consistent observer and persistent evidence (the EWMA beyond the limit, not one wild
    sample), when every other observer shows the fault in its innovation averages (``K``, as
    they were before this sample) by ``K_adopt`` more than this one (``cleanest``, per channel,
    :func:`_clearly_cleanest`): an entry on ambiguous
    evidence (an angle drifting or its velocity biased, a slow fault on another channel
    integrated into this one) must not spread. And only a channel alone in the set, now and
    at the last sample: the innovation averages of a channel in the set start afresh, so the
    observer whose evidence was against *another* channel of the set looks the cleanest (a
    10 sigma/s q1'' drift on the eval's tuning laps, seed 4, went {q1''} -> {q1'} -> {q1',
    q1''}, and every observer adopted the q1' observer, which had integrated the drift: the
    drift was named q1' and q1 on 99 % of its samples, and the alarm outlasted it by 0.5 s).
    """
    members = sum(faulty[i] + excluded[i] for i in range(NZ))
    alone = [members - faulty[c] - excluded[c] == 0 for c in range(NZ)]
    return [faulty[c] * (run[c] < P_["n_confirm"]) * consistent[c] * persistent[c] * alone[c]
            * cleanest[c] for c in range(NZ)]


def _adopt(post, entered):
    """Every observer adopts the state of the observer of a channel that has just entered
    the faulty set with a consistent observer.

    Until now every observer but the channel's own used its values: a slow fault
    (a drift) has been integrated into their estimates of the channel *and* of
    what follows from it (a velocity drift into the angle), and only the
    observer that never used the channel is clean. Its state and covariance
    replace every other observer's (their own channels' histories, which it
    used, are still trusted). With several entering at once the last one wins.
    """
    return _take_states(post, [[(c, entered[c]) for c in range(NZ) if c != j] for j in range(NZ)])


def _take_states(post, takes):
    """Observer ``j`` takes observer ``c``'s state and covariance (from ``post``) for each
    ``(c, when)`` of ``takes[j]`` whose ``when`` is 1, the last of them winning."""
    out = []
    for (xj, Pj), take in zip(post, takes):
        for c, when in take:
            xj = _select(when, post[c][0], xj)
            Pj = _select(when, post[c][1], Pj)
        out.append((xj, Pj))
    return out


def _same_joint(j):
    """The other channels (0-based) of channel ``j``'s joint."""
    return [c for c in range(NZ) if JOINT[c] == JOINT[j] and c != j]


def _derivatives(j):
    """Channels (0-based) that measure a derivative of channel ``j``'s coordinate: the
    velocity and acceleration of an angle's joint, the acceleration of a velocity's."""
    return [c for c in _same_joint(j) if ORDER[c] > ORDER[j]]


def _next_derivative(j):
    """The channel (0-based) measuring the next derivative of channel ``j``'s coordinate (an
    angle's velocity, a velocity's acceleration), or None for an acceleration."""
    return next((c for c in _derivatives(j) if ORDER[c] == ORDER[j] + 1), None)


def _adopt_from_derivative(post, faulty, entered, strong):
    """An observer of a channel in the faulty set adopts the state of the observer of a
    derivative of the same joint's coordinate in the set too, when either has just entered.

    Observer ``j`` used the derivative channel ``c`` until ``c`` entered the set: a slow
    fault of ``c`` (a velocity drift) was integrated into its estimate of channel ``j``
    (the angle), which then looks faulty too. Observer ``c`` never used ``c``: its estimate
    of channel ``j`` is the one to test ``j`` against.
    """
    return _take_states(post, [[(c, faulty[j] * faulty[c] * ca.logic_or(entered[j], entered[c])
                                 * (1 - strong[j])) for c in _derivatives(j)] for j in range(NZ)])


def _derivative_stepped(nu, nu_prev, ze_prev, excluded, sharp, frozen, run, settle, T_limit):
    """A derivative's drift that ended: its integral's exclusion re-tested.

    The observer without an angle integrates its joint's velocity: under a slow velocity
    fault (a drift) the angle's residual creeps past the limit and the angle enters the
    set, while the velocity's own observer, anchored to its reading, follows much of the
    drift. When the drift ends, every observer keeps the angle it integrated (the others
    through the angle's prior while it is out) and the angle stayed excluded until
    ``max_exclusion``; but the velocity's residual steps back across zero, from the side of
    the drift to the sign of the angle's residual (the integrated drift's). So a channel in
    the set that did not enter on a step (``sharp``) is re-tested when the residual of the
    next derivative of its coordinate (an angle's velocity, a velocity's acceleration), not
    frozen, jumps that way by more than 1.22 limits (``1.5 T_limit`` in squares; the end of
    a 10 sigma/s drift jumped 5.5-7 noise stds in one or two samples): its exclusion ends
    and every observer restarts it from the measurement, and the derivative's fault is taken
    to end there too (its observer restarts it, and the jump is not judged). A fault that
    entered on a step keeps its evidence (two faults on one joint); so does one whose next
    derivative's residual did not cross over (an angle's own drift: its velocity's residual
    only jumps on noise, measured to re-test a q1 drift on its acceleration's noise when
    every higher derivative was allowed).

    A smaller fault of the derivative ends without a jump beyond the noise (a 3-sigma bias on
    q2', too small to be named itself, integrated into q2, which was named): its residual
    *average* (``ze``, at the last sample) then settles beyond the limit on the side of the
    lower channel's (the integral stays, the rate's offset has gone; while the rate's fault is
    on, its average is near zero or on the other side). The same re-test then, once the lower
    channel has been in the set for ``settle`` samples (the average has forgotten the samples
    before its entry, when it could lie on either side). Never for a frozen channel (its
    fault has not ended: a stuck q2 from the first sample was restarted in every observer
    from its held reading). Measured: near-threshold biases
    (``benchmarks/sweep_near_threshold_biases.py``) whose alarm outlasted them 37 -> 28 of 576
    runs, 5 and 10 sigma/s rate drifts (``sweep_drift_latches.py``) 47 -> 28 of 576, under
    either timing.

    The mirror case: the lower channel's own drift named as the derivative's fault (a 10
    sigma/s q1 drift read as a q1' offset: the observer without q1' follows the ramp as a
    velocity offset, and every observer takes in the drifted angle). At the drift's end the
    angle steps back and enters the set on a step, and only its own reading knows where it is
    (its velocity is out of every observer): it was kept until ``max_exclusion``. So a channel
    that entered on a step at the last sample, while the next derivative has been in the set
    for more than ``settle`` samples (not entered with it: two faults on one joint keep their
    evidence) and the step lies on the side of the derivative's residual average (the drift's
    end undoes what the derivative's observer saw), is re-tested at once, and the derivative
    taken to end. Measured: a fresh evaluation set (`eval_fdi_model.py --seeds 201-205
    --windows 0.9:1.8,3.2:4.1,5.0:5.6`, Gauss-Seidel) q1 drift alarm end inf -> 130 ms, its
    false alarms outside the post-fault window 13.8 -> 0 %; `sweep_drift_latches.py` 28 -> 26 of
    576; the tuning and held-out sets, the near-threshold sweep and the start-up sweep from 0.2 s
    unchanged, from the first sample the z6 drift's alarm after it 21.2 -> 7.4 %.

    Returns per channel whether it is re-tested as the lower one, and as the derivative.
    """
    lower, upper = [0] * NZ, [0] * NZ
    for j in range(NZ):
        c = _next_derivative(j)
        if c is not None:
            rate_ended = (excluded[j] * (1 - sharp[j])
                          * ca.logic_or(((nu[c] - nu_prev[c]) ** 2 > 1.5 * T_limit)
                                        * (nu_prev[c] * nu[j] < 0) * (nu[c] * nu[j] > 0),
                                        (run[j] >= settle) * (ze_prev[c] ** 2 > T_limit)
                                        * (ze_prev[c] * ze_prev[j] > 0)))
            own_drift_ended = (excluded[j] * sharp[j] * (run[j] == 1) * excluded[c] * (run[c] > settle)
                               * (nu_prev[j] * ze_prev[c] > 0))
            lower[j] = upper[c] = (1 - frozen[j]) * (1 - frozen[c]) * ca.logic_or(rate_ended, own_drift_ended)
    return lower, upper


def _overfull(excluded, strong, stable, hold):
    """Exclusions re-tested because the set has grown beyond what the bank tells apart.

    The bank is built for one or two faults: a set of more than two channels, unchanged for
    ``hold`` samples (``overfull_hold``; e.g. an acceleration drift integrated into its joint's
    velocity and angle), has its exclusions re-tested. Not a clear fault's (its residual beyond
    twice the limit since it entered, ``strong``) while some channel of the set is not one: two
    10-sigma biases on q1 and q1' are clear, a healthy q2' that enters beside them is not, and
    re-testing the biases restarted every observer from the biased readings; at their end q1
    was kept until max_exclusion, the rest of the lap in alarm (seed 305 of a fresh set under
    Jacobi, `eval_fdi_model.py --seeds 301-305 --windows 1.2:2.0,...`; also the z1+z5 pair).
    With every channel of the set clear, every one is re-tested, as before.

    Returns per channel whether its exclusion ends for this.
    """
    unclear = sum(excluded[c] * (1 - strong[c]) for c in range(NZ)) > 0
    crowded = (sum(excluded[c] for c in range(NZ)) > 2) * (stable >= hold)
    return [excluded[j] * crowded * (1 - strong[j] * unclear) for j in range(NZ)]


def _forgotten(lam, share=0.03):
    """Samples after which an EWMA of weight ``lam`` keeps less than ``share`` of what it held
    (10 at ``lambda`` = 0.3)."""
    return ca.log(share) / ca.log(1 - lam)


def _angle_steps(zin, mid, priors, excluded, frozen, during, T_limit, par):
    """Angles whose reading steps off every other observer's estimate during the start-up.

    Until ``anchor_start`` an angle's own observer knows it from the dynamics
    alone (q1 to 17-30 noise stds, q2 to 5-6; a rate's is pinned by the angles' differences),
    too loosely to see a fault begin, but every other observer has used the
    channel at full weight: a reading off their estimates (``mid``, before this
    sample's channels) is a fault starting now. Off the estimate of *every* one
    of them: one that used a faulty velocity of the joint has integrated it
    into the angle, the one without it has not. Only for an angle outside the
    faulty set and not frozen (a frozen one is in the set anyway, and the others
    have followed the held value), while ``during``. Returns per channel (0 for
    the rates) whether it stepped, the squared normalised step (against the
    nearest estimate) and the step against the others' mean prior (the value
    before it, which :func:`_hand_over` gives the channel's observer).
    """
    stepped, step2, step = [0] * NZ, [0] * NZ, [0] * NZ
    for c in (c for c in range(NZ) if ORDER[c] == 0):
        others = [j for j in range(NZ) if j != c]
        step2[c] = ca.mmin(ca.vertcat(*[(zin[c] - mid[j][0][c]) ** 2 / (mid[j][1][c, c] + par["sigma"][c] ** 2)
                                        for j in others]))
        stepped[c] = during * (1 - excluded[c]) * (1 - frozen[c]) * (step2[c] > T_limit)
        step[c] = zin[c] - _others_prior(priors, c)
    return stepped, step2, step


def _misled(K, consistent, DF, faulty, excluded, P_):
    """Observers misled by a fault that was never isolated, and the observer they adopt.

    A fault learnt by every observer that used it (one present from the start,
    into their disturbance torques) that has ended: those observers show a
    persistent offset of their innovations (``K``), while an observer that never
    used the channel agrees with every channel it uses and with its own reading
    (outside the faulty set; its residual and their average within one std: a
    fault still on, seen weakly, keeps them above). Left alone they would judge
    their own channels by the model they learnt from the fault, and exclude a
    healthy one. Only once at least two are grossly off (beyond ``K_misled``):
    one observer off on its own is the business of the isolation rules. Every
    observer that then does not vouch for its channel (``K`` beyond ``K_limit``,
    and ``K_adopt`` beyond the source's) adopts the agreeing observer with the
    smallest ``K``: one that used the fault without the channel that contradicts
    it (a velocity bias integrated into the angle by the observer without the
    angle) is off in its own channel only. Returns ``(misled, source)``, the
    source 1-based.
    """
    eligible = [(1 - faulty[c]) * (1 - excluded[c]) * consistent[c] * (DF[c] <= 1) for c in range(NZ)]
    K_src = ca.mmin(ca.vertcat(*[ca.if_else(eligible[c], K[c], 1e30) for c in range(NZ)]))
    src = _argmax([ca.if_else(eligible[c], -K[c], -1e30) for c in range(NZ)])
    split = sum(K[j] >= P_["K_misled"] for j in range(NZ)) >= 2
    misled = [(P_["K_misled"] > 0) * (K_src < 1e29) * split * (K[j] > P_["K_limit"])
              * (K[j] - K_src >= P_["K_adopt"]) for j in range(NZ)]
    return misled, src


def _state_of(post, which):
    """Observer ``which``'s (1-based) state and covariance from ``post``, selected
    arithmetically (observer 1's when ``which`` names none)."""
    src_x, src_P = post[0]
    for c in range(1, NZ):
        src_x = _select(which == c + 1, post[c][0], src_x)
        src_P = _select(which == c + 1, post[c][1], src_P)
    return src_x, src_P


def _restart_inconsistent(post, consistent, calm, alarm, sensor):
    """Restart inconsistent observers from the isolated channel's (consistent) observer.

    While the alarm names a channel whose observer is consistent, that
    observer never used the faulty channel: every other observer that
    contradicts its own measurements (it used the fault, e.g. a fault present
    from the start, and its estimate of its own channel, which only the
    model can correct, went astray) restarts from it, state and covariance.
    With two faults at once no observer is consistent until the first is
    excluded, so a second fault's observer is never overwritten by one that
    used it. Returns the observers and which of them restarted.
    """
    src_x, src_P = _state_of(post, sensor)
    source_ok = sum((sensor == c + 1) * consistent[c] for c in range(NZ))
    new_obs, resets = [], []
    for j in range(NZ):
        reset = alarm * (sensor != j + 1) * (1 - calm[j]) * source_ok
        new_obs.append((_select(reset, src_x, post[j][0]), _select(reset, src_P, post[j][1])))
        resets.append(reset)
    return new_obs, resets


def _reopen(P_, when):
    """Covariance added to an observer's disturbance torques ``d`` (their prior variance)
    when ``when``."""
    add = [0] * NX
    for i in observer.D_INDEX:
        add[i] = when * P_["d_std0"] ** 2
    return ca.diag(ca.vertcat(*add))


def _argmax(values):
    """1-based index of the largest of ``values`` (first on ties)."""
    best, top = ca.SX(1), values[0]
    for j in range(1, len(values)):
        best = ca.if_else(values[j] > top, j + 1, best)
        top = ca.fmax(top, values[j])
    return best


def _isolate(DF, consistent, J, excluded, strong, frozen, T_limit, T_candidate, T_stay, alarm,
             sensor_prev, cleanest, started=1):
    """The faulty set and the most likely channel.

    The most likely channel is the hypothesis that explains the data best:
    among the candidates (``DF_j`` above ``T_candidate``, or an acceleration named on the
    others' evidence, below: the data speak
    against the channel at all), the one whose observer's innovations on the
    channels it uses are the most consistent (smallest ``J_j``, the sum of
    their squared averages). Under a fault on channel c every observer but c's
    is fed it; the residual of another channel may even exceed c's own (a
    velocity drift integrated into the angle by the observer without the
    angle), but only the observer without c sees its other channels agree.
    Without a candidate, the largest DF. When there is an alarm the most
    likely channel is always in the set. It enters alone; a further channel
    enters (above the limit, with a consistent observer) only once the most
    likely one is out of every observer: with two faults at once each observer
    is corrupted by the other one, so they enter one after the other. A channel
    in the set stays while its decision function exceeds the limit, or, once
    its residual has been clearly beyond it (``strong``), ``T_stay`` (below
    the limit: with the channel out of every observer its true value is known
    less well, e.g. an angle whose velocity is out too only through the
    dynamics, and a clear fault is kept on weaker evidence than it took to
    raise it; it ends with the step back, see "Recovery"); while one does,
    the most likely channel is chosen among those.

    *Named on the others' evidence.* An acceleration's own residual is its weakest evidence
    (its observer knows q'' to about 1.5 noise variances without it): an undetected bias of
    3-5 noise stds on q2'' is integrated by the observer without q2' into a velocity error,
    q2' raises the alarm, and what points at q2'' is that its observer alone shows no
    persistent innovation (``K``) while every other one does. So an acceleration whose
    observer is clearly the cleanest (``cleanest``: ``K`` below every other observer's by
    ``K_adopt``, as they were before this sample) is a candidate whatever its ``DF``. And once the
    acceleration is in the set every observer drops its innovations on it (they start
    afresh), so the evidence that named it is gone at the next sample, where it would leave
    the set and the velocity take its place (then every observer integrates the bias, and
    the alarm outlasted it by about 1 s): an acceleration that was the most likely channel at
    the last sample stays in the set while it is a candidate and its observer is still
    clearly the cleanest; the velocity then enters beside it and adopts its observer
    (:func:`_adopt_from_derivative`). Only after the start-up (``anchor_start``: before it the
    innovation averages carry the start transient; the shipped scenarios' q2 bias from the
    first sample was named q1'' on its first alarmed sample). Only for accelerations: the
    same rules on velocities (a velocity drift reads like an acceleration bias of a tenth of
    its rate) and angles kept near-threshold angle biases in the set after they ended
    (docs/NOTES.md).

    A frozen channel (its reading repeats exactly) is in the set, and is the most likely
    one (the frozen one with the largest DF, if several are).
    """
    above = [DF[j] > T_limit for j in range(NZ)]
    kept = [excluded[j] * (DF[j] > ca.if_else(strong[j], T_stay, T_limit)) for j in range(NZ)]
    # (an acceleration whose observer is clearly the cleanest is a candidate whatever its own DF,
    # and, named the most likely channel at the last sample, stays in the set while it is so:
    # see "named on the others' evidence" above)
    named_on_others = [started * cleanest[j] if ORDER[j] == 2 else 0 for j in range(NZ)]
    candidate = [ca.logic_or(DF[j] > T_candidate, named_on_others[j]) for j in range(NZ)]
    kept = [ca.logic_or(kept[j], excluded[j] * (sensor_prev == j + 1) * named_on_others[j]) for j in range(NZ)]
    # (a clear fault on a channel whose next derivative is in the set too stays: its estimate is
    # then the integral of the derivative's estimate, which wanders, and its residual fading is
    # no sign of recovery; it ends with its step back, or when re-tested. Only in a set of two:
    # a larger one is beyond what the bank tells apart, and is re-tested as a whole)
    pair = ca.sum1(excluded) <= 2
    kept = [ca.logic_or(kept[j], excluded[j] * strong[j] * excluded[d] * pair) if d is not None else kept[j]
            for j, d in ((j, _next_derivative(j)) for j in range(NZ))]
    # (while a channel of the set is kept, the most likely one is one of them)
    held = sum(kept) > 0
    cost = [ca.if_else(ca.if_else(held, kept[j], candidate[j]), J[j], 1e30)
            for j in range(NZ)]
    any_candidate = ca.mmin(ca.vertcat(*cost)) < 1e29
    best = alarm * ca.if_else(sum(frozen) > 0, _argmax([frozen[j] * (1 + DF[j]) for j in range(NZ)]),
                              _argmax([ca.if_else(any_candidate, -cost[j], DF[j]) for j in range(NZ)]))
    best_in = sum((best == j + 1) * excluded[j] for j in range(NZ))
    faulty = [alarm * ca.logic_or(ca.logic_or(ca.logic_or(best == j + 1, kept[j]), frozen[j]),
                                  above[j] * consistent[j] * best_in) for j in range(NZ)]
    return faulty, best


#: The discrete state after the observers, in order: (name, size).
_STATE_TAIL = (("e", NZ), ("r", NZ), ("nu", NZ), ("ze", NZ), ("g", NZ * NG), ("correction_prev", NZ),
               ("correction", NZ), ("zest", NZ), ("DF", NZ), ("C", NZ), ("tau1", 2), ("tau2", 2),
               ("rough", 2), ("faulty", NZ), ("run", NZ), ("peak", NZ), ("sharp", NZ), ("trusted", NZ), ("repeats", NZ),
               ("unreliable", NZ), ("stable", 1), ("T", 1), ("Q", 1), ("alarm", 1), ("sensor", 1),
               ("alarm_run", 1), ("reported", 1))


def _unpack(zs):
    """Split the discrete-state vector into named pieces."""
    i = 0

    def take(n):
        nonlocal i
        v = zs[i:i + n]
        i += n
        return v

    k = take(1)
    t_last = take(1)
    z_last = take(NZ)
    obs = []
    for _ in range(NZ):
        x = take(NX)
        obs.append((x, ca.reshape(take(NX * NX), NX, NX)))
    out = {"k": k, "t_last": t_last, "z_last": z_last, "obs": obs}
    for name, n in _STATE_TAIL:
        out[name] = take(n)
    assert i == zs.numel()
    return out


def _checks(p, P):
    """Initialization checks: the parameters the filters divide by or take roots of."""
    def check(name, violated, message, *values):
        return Check(ca.Function(name, [p], [ca.vertcat(violated, *values)]), message)

    checks = [
        check("sample_period", P["Ts"] <= 0, "fdi_model: Ts=%g s must be positive", P["Ts"]),
        check("alpha", ca.logic_or(P["alpha"] < 1e-15, P["alpha"] >= 0.5),
              "fdi_model: alpha=%g must lie in [1e-15, 0.5) (false alarms per sample)",
              P["alpha"]),
        check("lambda", ca.logic_or(P["lambda"] <= 0, P["lambda"] > 1),
              "fdi_model: lambda=%g must lie in (0, 1] (1: no EWMA)", P["lambda"]),
        check("sigma_tau", P["sigma_tau"] <= 0, "fdi_model: sigma_tau=%g N.m must be positive",
              P["sigma_tau"]),
        check("delay_bounds", P["delay_min"] > P["delay_max"],
              "fdi_model: delay_min=%g must not exceed delay_max=%g", P["delay_min"],
              P["delay_max"]),
    ]
    # the parameters' domains, by kind: a value outside one runs, but as another detector
    # (lambda_g = 0 or anchor_start = -1 alarmed on 98 % of fdi_model's lap)
    for name in ("gate", "clip", "reinit_gate", "m1", "m2", "l1", "l2", "init_factor", "C_limit", "C_reopen",
                 "K_limit", "alarm_now"):
        checks.append(check(name, P[name] <= 0, f"fdi_model: {name}=%g must be positive", P[name]))
    for name in ("tau_timing", "delay_std0", "sigma_delay", "sigma_jerk", "sigma_jump", "jump_gain", "jump_max",
                 "jump_step", "jump_free", "sigma_d", "d_std0", "b_std0", "sigma_b", "d_release", "own_weight",
                 "anchor_gate", "end_ratio", "T_candidate", "stay_ratio", "K_adopt", "K_misled", "K_trust",
                 "reconstruction_sd_max", "precision_ratio", "precision_ratio_rate", "steady_max", "C_trust",
                 "confirm_now", "correction_min", "correction_rate", "correction_max"):
        checks.append(check(name, P[name] < 0, f"fdi_model: {name}=%g must not be negative", P[name]))
    for name in ("lambda_rough", "lambda_c", "lambda_g"):
        checks.append(check(name, ca.logic_or(P[name] <= 0, P[name] > 1),
                            f"fdi_model: {name}=%g must lie in (0, 1] (an EWMA weight)", P[name]))
    checks.append(check("correction_fade", ca.logic_or(P["correction_fade"] < 0, P["correction_fade"] > 1),
                        "fdi_model: correction_fade=%g must lie in [0, 1] (a factor per sample)",
                        P["correction_fade"]))
    for name, least in (("delay_start", 0), ("anchor_start", 0), ("n_frozen", 0), ("overfull_hold", 0),
                        ("n_warmup", 0), ("trust_window", 0), ("max_exclusion", 1), ("retest", 1),
                        ("n_alarm", 1), ("n_confirm", 1)):
        checks.append(check(name, P[name] < least, f"fdi_model: {name}=%g must be at least {least} (samples)",
                            P[name]))
    for i in range(1, NZ + 1):
        checks.append(check(f"sigma_{i}", P[f"sigma[{i}]"] <= 0,
                            "fdi_model: sigma[%g]=%g must be positive (the noise std of channel "
                            "%g, as the sensors block has it)", i, P[f"sigma[{i}]"], i))
        for name in ("scale", "scale_e"):
            checks.append(check(f"{name}_{i}", P[f"{name}[{i}]"] <= 0,
                                f"fdi_model: {name}[%g]=%g must be positive (rerun armcosim fit-fdi)",
                                i, P[f"{name}[{i}]"]))
    return checks


def fdi_model_block() -> Block:
    """The model-based detector block (see module docstring)."""
    parameters, inputs, outputs = _parameters(), _inputs(), _outputs()
    discrete = _discrete_states()
    t, x, zs, u, p = symbols({"z": len(discrete), "u": len(inputs), "p": len(parameters)})
    P_, U = Named(parameters, p), Named(inputs, u)
    par = {n: P_[n] for n in ("Ts", "sigma_tau", "sigma_jerk", "sigma_d", "d_std0", "gate",
                              "init_factor", "own_weight", "delay0", "delay_std0", "sigma_delay", "delay_min",
                              "delay_max", "b_std0", "sigma_b")}
    par["sigma"] = P_.vector("sigma", NZ)
    par["model"] = tuple(P_[n] for n in ("m1", "m2", "l1", "l2", "g"))
    scale, lam, alpha = P_.vector("scale", NZ), P_["lambda"], P_["alpha"]
    scale_e = P_.vector("scale_e", NZ)
    z_raw, tau_raw = U.vector("z", NZ), U.vector("tau", 2)

    st = _unpack(zs)
    k = st["k"]
    first = k < 0.5
    # a reading that is not a finite number (NaN, inf: a dead sensor's driver, an overflow) is
    # wrong beyond doubt: the channel is faulty at once and its last finite reading stands in
    # for it, so nothing non-finite enters the observers (a non-finite torque: the last one)
    invalid = [1 - _finite(z_raw[c]) for c in range(NZ)]
    zin = ca.vertcat(*[ca.if_else(invalid[c], st["z_last"][c], z_raw[c]) for c in range(NZ)])
    tau = ca.vertcat(*[ca.if_else(_finite(tau_raw[i]), tau_raw[i], st["tau1"][i]) for i in range(2)])
    # the sample periods since the last sample processed (1 but after a skipped instant)
    gap = (t - st["t_last"]) / P_["Ts"]
    par["elapsed"] = ca.if_else(first, 1, ca.fmax(ca.floor(gap + 0.5), 1))
    excluded = st["faulty"]
    # a frozen reading: a channel repeating its last value exactly while others deliver new
    # samples (a stuck sensor holds one noisy reading; a healthy one's noise never repeats it)
    # is faulty whatever its residual, which is small while the motion passes the held value
    same = [zin[c] == st["z_last"][c] for c in range(NZ)]
    repeats = [ca.if_else(first, 0, same[c] * (st["repeats"][c] + par["elapsed"])) for c in range(NZ)]
    # (and a channel whose readings were not numbers is trusted again after n_frozen finite ones:
    # a sensor that drops out intermittently delivers healthy-looking readings in between)
    unreliable = [ca.if_else(invalid[c], P_["n_frozen"], ca.fmax(st["unreliable"][c] - 1, 0))
                  for c in range(NZ)]
    frozen = [ca.logic_or(ca.logic_or((P_["n_frozen"] > 0) * (repeats[c] >= P_["n_frozen"]), invalid[c]),
                          st["unreliable"][c] > 0) for c in range(NZ)]
    # every reading frozen: nothing is measured (a dead bus)
    blind = sum(frozen) >= NZ
    # a sample identical to the last one processed changes nothing: at its own instant it is
    # that sample seen again (a master that reads the outputs before it sets the inputs), at a
    # later one no new measurement either (a master that steps the detector over several
    # sample periods holds its inputs; so does a dead bus), and the next sample taken is
    # predicted over the whole time since the last one. Once every reading has repeated for
    # n_frozen sample periods the bus is dead, and every instant is taken (the model and the
    # torque are all there is)
    changed = sum(same) < NZ
    dead = (1 - first) * (1 - changed) * (gap > 0.5) * blind
    fresh = ca.logic_or(ca.logic_or(first, changed), dead)
    # torque roughness at the sample rate: a controller fed sampled measurements steps its
    # torque at every sample instant, so the acceleration over the interval is not the
    # one sampled at its ends; the steps show as second differences of the sampled torque
    d2 = tau - 2 * st["tau1"] + st["tau2"]
    lam_r = P_["lambda_rough"]
    rough = ca.if_else(k < 1.5, 0, (1 - lam_r) * st["rough"] + lam_r * d2**2)
    # (no second difference yet at the first two samples: assume the worst)
    jump = ca.if_else(k < 1.5, P_["jump_max"],
                      ca.fmin(ca.sqrt(P_["sigma_jump"] ** 2 + P_["jump_gain"] ** 2 * rough),
                              P_["jump_max"]))
    dtau = ca.if_else(first, ca.DM.zeros(2), tau - st["tau1"])
    # a large torque change over the last interval (a controller's reaction to a new
    # accommodated measurement, a transient) is a step of the accelerations at its start,
    # of about M^-1 dtau: no roughness average foresees it. With the measurements lagging
    # the torque (a master one step late) the change acted over the interval before: either
    # of the last two changes allows a step
    dtau_prev = ca.if_else(k < 1.5, ca.DM.zeros(2), st["tau1"] - st["tau2"])
    change = ca.fmax(ca.norm_2(dtau), ca.norm_2(dtau_prev))
    step = P_["jump_step"] * ca.fmax(change - P_["jump_free"], 0)
    jump = ca.sqrt(jump**2 + step**2)
    # the same steps make the torque behind a sampled acceleration uncertain whenever the
    # acceleration was not sampled at the instant the torque was (a master that delivers
    # either a communication step late): a share tau_timing of the torque's roughness
    par["sigma_tau_eff"] = ca.sqrt(par["sigma_tau"] ** 2 + P_["tau_timing"] ** 2 * rough)
    # the torque's rate per sample for the lag model, over the last two intervals: a controller
    # fed sampled measurements steps its torque early in each interval, and the step is on both
    # sides of the lag (the acceleration sampled a few ms before the torque is read is after the
    # step too); averaged over two intervals the random steps weigh half
    rate = ca.if_else(k < 1.5, dtau, (tau - st["tau2"]) / 2)
    T_limit, _ = limits(alpha)
    # the lag is learnt once the start-up transient is over: the torque then changes slowly
    # enough for a lag to be told from the model's other errors (before, its uncertainty
    # counts as torque noise)
    par["learn_delay"] = k + 1 > P_["delay_start"]
    predicted = [_predict(*st["obs"][j], jump, par) for j in range(NZ)]
    # the observers start from the first sample, and start again from a sample of the warm-up
    # that lies further than reinit_gate std from every observer's prediction on some channel:
    # they started from values that were not the plant's. A master whose initialization does
    # not settle the loop plant -> sensors -> detector delivers such a first sample (Ecos
    # propagates the initial outputs once: an acceleration computed at zero torque; fmpy.ssp
    # starts every connector at 0), which the filters would learn into their model unknowns
    # and alarm on for the rest of the run
    first = ca.logic_or(first, (k + 1 <= P_["n_warmup"])
                        * _implausible(predicted, zin, P_["reinit_gate"], par))
    priors = [(_select(first, x0, xp), _select(first, P0, Pp))
              for (x0, P0), (xp, Pp) in zip([_initial(j, zin, par) for j in range(NZ)], predicted)]
    # the anchor on the own channel starts after the start-up: a channel faulty from the
    # start must first be found from the model alone
    anchor = ca.if_else(k + 1 > P_["anchor_start"], P_["own_weight"], 0)
    # 1. every observer's torque balance, and its residual and consistency on this sample
    #    before any channel of it is used
    mid, e_new, r_new, DF, C, ended, g_new, K, J, persistent, nu_new, ze_new = ([] for _ in range(12))
    innovations = [_innovations(j, *priors[j], zin, tau, rate, excluded, par) for j in range(NZ)]
    # (every normalised residual first: a derivative's drift that ends re-tests its integral's
    # exclusion, _derivative_stepped)
    nu_step = [inn[2] / (scale[c] * ca.sqrt(par["sigma"][c] ** 2 + inn[3])) for c, inn in enumerate(innovations)]
    retest_lower, retest_upper = _derivative_stepped(nu_step, st["nu"], st["ze"], excluded, st["sharp"], frozen,
                                                     st["run"], _forgotten(lam), T_limit)
    # a channel of the set is a clear fault once its residual has been beyond twice the limit
    # (in std) since it entered
    strong = [st["peak"][j] ** 2 > 4 * T_limit for j in range(NZ)]
    overfull = _overfull(excluded, strong, st["stable"], P_["overfull_hold"])
    for j in range(NZ):
        xj, Pj, residual, variance, nis, innov = innovations[j]
        # the signed innovations' EWMA: a slow fault on a channel the observer uses shows as a
        # persistent offset of its innovations long before it raises their mean square
        lc = P_["lambda_g"]
        # (an excluded channel's average starts afresh when it is used again)
        use = [1, 1] + [1 - excluded[c] for c in range(NZ)]
        g_j = [ca.if_else(first, 0, use[i] * ((1 - lc) * st["g"][NG * j + i] + lc * innov[i]))
               for i in range(NG)]
        g_new += g_j
        K.append(_innovation_peak(g_j, lc))
        J.append(sum(g**2 for g in g_j) * (2 - lc) / lc)
        mid.append((xj, Pj))
        noise, sd2 = par["sigma"][j] ** 2, par["sigma"][j] ** 2 + variance
        nu_raw = nu_step[j]
        nu = ca.fmin(ca.fmax(nu_raw, -P_["clip"]), P_["clip"])
        # variance of the EWMA of nu: the noise part is averaged, the estimation error (slowly
        # varying) is not
        v_e = (noise * lam / (2 - lam) + variance) / sd2
        # the end of a fault on a channel judged faulty is a step back of its residual: the
        # residual (in noise stds, whatever the observer's own uncertainty, which grows while
        # the channel is out) was above twice the limit at the last sample and falls at once to
        # a fraction of it. The EWMA restarts from this sample, and the observer restarts its
        # channel from the measurement (its model-only estimate may carry an error the fault
        # hid)
        r_raw = residual / par["sigma"][j]
        r_prev = st["r"][j]
        end = (excluded[j] * (r_prev**2 > 4 * T_limit)
               * (r_raw * ca.sign(r_prev) < P_["end_ratio"] * ca.fabs(r_prev)))
        # (or a smaller one, a drift's at its end, that jumps across zero by more than 1.73 limits)
        end = ca.logic_or(end, excluded[j] * (r_raw * r_prev < 0) * ((r_raw - r_prev) ** 2 > 3 * T_limit))
        # an exclusion is re-tested after max_exclusion samples: the observer trusts the
        # measurement again. A constant fault that long is then forgotten (its alarm ends);
        # an observer that drifted while the channel was out (its own estimate carries a
        # fault of another channel, which has ended) stops latching the channel
        # (an exclusion that never saw a clear fault, strong, after retest samples)
        longest = ca.if_else(strong[j], P_["max_exclusion"], P_["retest"])
        end = ca.logic_or(end, excluded[j] * (st["run"][j] >= longest))
        end = ca.logic_or(end, ca.logic_or(retest_lower[j], retest_upper[j]))
        # a set of more than two channels is beyond what the bank tells apart (_overfull)
        end = ca.logic_or(end, overfull[j])
        # (a frozen channel's fault has not ended, however long it lasts)
        ended.append(end * (1 - frozen[j]))
        r_new.append(ca.if_else(first, 0, r_raw))
        ej = ca.if_else(ca.logic_or(first, retest_upper[j]), 0,
                        ca.if_else(end, lam * nu, (1 - lam) * st["e"][j] + lam * nu))
        e_new.append(ej)
        # the sample alone or the EWMA, whichever says more (T_limit is Bonferroni over both)
        ze = ej / (scale_e[j] * ca.sqrt(v_e))
        nu_new.append(ca.if_else(first, 0, nu_raw))
        ze_new.append(ze)
        DF.append(ca.fmax(nu**2 * (1 - retest_upper[j]), ze**2))
        persistent.append(ze**2 > T_limit)
        C.append(ca.if_else(first, 1, (1 - P_["lambda_c"]) * st["C"][j] + P_["lambda_c"] * nis))
    # an angle's step during the start-up enters the set on its own evidence (_angle_steps)
    during = (k + 1 > P_["n_warmup"]) * (k + 1 <= P_["anchor_start"])
    stepped, step2, step = _angle_steps(zin, mid, priors, excluded, frozen, during, T_limit, par)
    for c in (c for c in range(NZ) if ORDER[c] == 0):
        DF[c] = ca.fmax(DF[c], stepped[c] * step2[c])
        # (the channel is judged from now on against the value before the step, see the hand-over
        # below: its last residual, which the end rule compares the next one with, is the step)
        r_new[c] = ca.if_else(stepped[c], step[c] / par["sigma"][c], r_new[c])
        nu_new[c] = ca.if_else(stepped[c], ca.sign(step[c]) * ca.sqrt(step2[c]), nu_new[c])
    # 2. the verdict on this sample
    T = ca.mmax(ca.vertcat(*DF))
    # (an alarm also lasts while a channel of the set is kept, see _isolate)
    T_stay = P_["stay_ratio"] * T_limit
    any_frozen = sum(frozen) > 0
    alarm = (k + 1 > P_["n_warmup"]) * ca.logic_or(ca.logic_or(
        T > T_limit, sum(excluded[j] * strong[j] * (DF[j] > T_stay) for j in range(NZ)) > 0),
        any_frozen)
    consistent = [ca.logic_and(C[j] <= P_["C_limit"], K[j] <= P_["K_limit"]) for j in range(NZ)]
    # (the observers' innovation peaks before this sample: an exclusion restarts them)
    K_prev = [_innovation_peak([st["g"][NG * j + i] for i in range(NG)], P_["lambda_g"]) for j in range(NZ)]
    # (observers that alone show no sign of a fault, by K_adopt: evidence for the isolation and
    # for the hand-over, _isolate and _sources)
    cleanest = [_clearly_cleanest(K_prev, c, P_["K_adopt"]) for c in range(NZ)]
    started = k + 1 > P_["anchor_start"]
    faulty, sensor = _isolate(DF, consistent, J, excluded, strong, frozen, T_limit,
                              P_["T_candidate"], T_stay, alarm, st["sensor"], cleanest, started)
    # what the outputs report: a detection lasting n_alarm samples, one far beyond the limit, or
    # a frozen or non-finite reading (wrong beyond doubt). The set's own rules above act at once;
    # a lone sample beyond the limit, the residuals' tail, is not reported
    alarm_run = alarm * (st["alarm_run"] + 1)
    reported = alarm * ca.logic_or(ca.logic_or(alarm_run >= P_["n_alarm"], st["reported"]),
                                   ca.logic_or(T > P_["alarm_now"] * T_limit, any_frozen))
    # 3. the channels, without those judged faulty now (a fault found on this sample does not
    #    enter any observer)
    post = []
    for j in range(NZ):
        # the anchor skips a sample whose residual is off (the first samples of a fault, before
        # it is isolated, would otherwise be absorbed by it: a stuck angle's first 30 ms)
        held = ca.fabs(nu_new[j]) < P_["anchor_gate"]
        xj, Pj = _channel_updates(j, *mid[j], first, zin, faulty, anchor * held, par)
        post.append(_restart_channel(j, xj, Pj, zin[j], par["sigma"][j] ** 2, ended[j]))
    # (a channel re-tested for its derivative's drift restarts in every observer: each one took
    # in the drift's integral, the others through the channel's prior while it was out; its own
    # observer restarted it above, the re-test being one of its ends)
    for j in (j for j in range(NZ) if _next_derivative(j) is not None):
        post = [(xi, Pi) if i == j else _restart_channel(j, xi, Pi, zin[j], par["sigma"][j] ** 2, retest_lower[j])
                for i, (xi, Pi) in enumerate(post)]
    # a channel entering the faulty set: if its own observer is consistent it is the one to
    # believe (the others used the channel, and may have followed a slow fault or one present
    # from the start): the others adopt its state; if it is not, after the start-up (a
    # transient threw it off), it restarts its channel from the others' last estimate (during
    # the start-up an inconsistent own observer may still be converging away from a fault
    # present from the start, which the others followed)
    entered = [faulty[c] * (1 - excluded[c]) for c in range(NZ)]
    changed = sum(ca.fabs(faulty[c] - excluded[c]) for c in range(NZ)) > 0
    source = _sources(faulty, excluded, st["run"], consistent, persistent, cleanest, P_)
    post = _adopt(post, source)
    # observers misled by a fault that was never isolated, which has ended, adopt one that agrees
    misled, src = _misled(K, consistent, DF, faulty, excluded, P_)
    src_x, src_P = _state_of(post, src)
    post = [(_select(misled[j], src_x, xj), _select(misled[j], src_P, Pj)) for j, (xj, Pj) in enumerate(post)]
    # (and a channel entering on a step during the start-up: its own observer's estimate is
    # too loose to judge it by, the others' last estimate is the value before the step)
    post = _hand_over(post, priors, [entered[c] * ca.logic_or((1 - consistent[c]) * started,
                                                              stepped[c])
                                     for c in range(NZ)])
    post = _adopt_from_derivative(post, faulty, entered, strong)
    # the observers' disturbance estimates may have absorbed part of a fault before it was
    # isolated (or part of the reconstruction error after): let them settle again
    free_d = changed * P_["d_release"] ** 2
    release = ca.diag(ca.vertcat(*([0] * 6), free_d, free_d, *([0] * (NX - 8))))
    post = [(xj, Pj + release) for xj, Pj in post]
    # (an observer restarts only when grossly inconsistent, C above its limit: an innovation
    # average off, K, is what every observer fed a slow fault shows, handled by the adoption)
    post, resets = _restart_inconsistent(post, consistent, [C[j] <= P_["C_limit"] for j in range(NZ)],
                                         alarm, sensor)
    # an observer grossly inconsistent that no consistent one restarts (no alarm, or the alarm
    # names its own channel) has model unknowns that absorbed an error (e.g. an angle known from
    # the dynamics only while excluded) and, its innovations gated, cannot unlearn it: its
    # disturbance torques are reopened to their prior uncertainty
    post = [(xj, Pj + _reopen(P_, (C[j] > P_["C_reopen"]) * (1 - resets[j])))
            for j, (xj, Pj) in enumerate(post)]
    # an observer that took another's state starts its consistency afresh
    for j in range(NZ):
        fresh_j = ca.logic_or(ca.logic_or(resets[j], misled[j]),
                              sum(source[c] for c in range(NZ) if c != j) > 0)
        C[j] = _select(fresh_j, 1, C[j])
        # (and the EWMA of its channel's residual: that history is of the state it dropped)
        e_new[j] = _select(fresh_j, 0, e_new[j])
        for i in range(NG):
            g_new[NG * j + i] = _select(fresh_j, 0, g_new[NG * j + i])
    zest = [post[j][0][j] for j in range(NZ)]
    run = [faulty[c] * (st["run"][c] + 1) for c in range(NZ)]
    peak = [faulty[c] * ca.fmax(st["peak"][c], ca.fabs(nu_new[c])) * (1 - ended[c]) for c in range(NZ)]
    # (whether a channel entered on a step, beyond 1.41 limits at once: see _derivative_stepped)
    sharp = [faulty[c] * ca.if_else(entered[c], nu_new[c] ** 2 > 2 * T_limit, st["sharp"][c]) * (1 - ended[c])
             for c in range(NZ)]
    stable = ca.if_else(changed, 0, st["stable"] + 1)
    # accommodation: a channel's reconstruction is trusted after a confirmed, unchanged
    # isolation with a consistent observer (its innovations on every other channel and on the
    # torque balance agree with it: C and K), and stays trusted while the channel is in the
    # faulty set and its observer keeps agreeing with the other channels (C <= C_trust,
    # K <= K_trust: the correction's own torque step disturbs every observer for a few
    # samples). Always only while the reconstruction itself is precise (its own std within
    # reconstruction_sd_max noise stds: a channel whose value only a long integration knows
    # is not replaced) and at most two channels are judged faulty (beyond that the detector is
    # outside what it can tell apart: raw z is the safer guess). The size of the correction is
    # no safety rule (a stuck angle's error grows without bound as the arm moves): its
    # agreement with the other channels and the model is
    few = sum(faulty) <= 2
    recon_sd = [ca.sqrt(post[c][1][c, c]) for c in range(NZ)]
    # (precise: its std within reconstruction_sd_max noise stds, or within precision_ratio of the
    # correction it implies: a large fault present from the start is replaced by an estimate
    # far better than the measurement, though not yet within a few noise stds)
    # (angles only: a rate channel's reconstruction is pinned by the angle it integrates to, and
    # one that is not yet within a few noise stds is a transient's, e.g. the start-up's; and only
    # for an angle in the set since the start-up: one excluded later whose reconstruction is that
    # wide has an observer that integrated another channel's fault, e.g. a stuck velocity)
    from_start = [k + 1 - run[c] <= P_["anchor_start"] for c in range(NZ)]
    # (a rate channel's may be wider, within precision_ratio_rate of the correction, while the
    # correction holds still from sample to sample, within steady_max noise stds: an offset, e.g.
    # a bias, and not a stuck or slowly failing sensor, whose correction follows the motion)
    steady = [ca.fabs((zest[c] - zin[c]) - (st["zest"][c] - st["z_last"][c]))
              <= P_["steady_max"] * par["sigma"][c] for c in range(NZ)]
    # (a frozen channel is faulty beyond doubt, and its correction follows the motion: its
    # reconstruction replaces it, steady or not, while its std is below the correction, i.e.
    # while it is expected nearer the truth than the held reading; with an angle and its
    # velocity both frozen the joint is known from its acceleration alone, and a tighter
    # ratio let fdi_closed_loop diverge)
    ratio = [ca.if_else(frozen[c], 1, from_start[c] * P_["precision_ratio"] if ORDER[c] == 0
                        else steady[c] * P_["precision_ratio_rate"]) for c in range(NZ)]
    precise = [recon_sd[c] <= ca.fmax(P_["reconstruction_sd_max"] * par["sigma"][c],
                                      ratio[c] * ca.fabs(zest[c] - zin[c])) for c in range(NZ)]
    # (a fault far beyond the limit, e.g. a gain fault on an angle far from zero, is a step the
    # controller feels at once: it is confirmed by its first sample)
    clear = [ca.fabs(nu_new[c]) >= P_["confirm_now"] for c in range(NZ)]
    # (never while another channel of the same joint is in the set: with e.g. the angle and its
    # velocity both out, the angle is known from the dynamics only, and which of the two is
    # faulty is exactly what is in doubt; nor, once trusted, across a change of the set: a
    # channel entering is new evidence, and the trust is earned again)
    alone = [1 - sum(faulty[o] for o in _same_joint(c)) for c in range(NZ)]
    confirmed = [ca.logic_or((run[c] >= P_["n_confirm"]) * (stable >= P_["n_confirm"]), clear[c])
                 * consistent[c] for c in range(NZ)]
    # (trust is kept while the set is unchanged; a frozen channel needs no confirmation, only
    # its observer's agreement with the others)
    agrees = [(C[c] <= P_["C_trust"]) * (K[c] <= P_["K_trust"]) for c in range(NZ)]
    keeps_trust = [ca.logic_or(st["trusted"][c] * (1 - changed), frozen[c]) * agrees[c] for c in range(NZ)]
    # (nor is a frozen one in doubt beside another channel of its joint: its own fault is
    # certain, and its reconstruction's precision is what still guards it)
    trusted = [few * faulty[c] * precise[c] * ca.logic_or(alone[c] > 0, frozen[c])
               * ca.logic_or(confirmed[c], keeps_trust[c]) for c in range(NZ)]
    # the correction: bounded, grown at a bounded rate, dropped at once when not trusted
    bound = P_["correction_max"] * par["sigma"]
    rate = P_["correction_rate"] * par["sigma"]
    corr = []
    least = P_["correction_min"] * par["sigma"]
    for c in range(NZ):
        prev = st["correction"][c]
        wanted = zest[c] - zin[c]
        # a small fault costs the controller little, a wrong reconstruction much: correct only
        # faults above correction_min (kept down to half of it once applied)
        worth = ca.fabs(wanted) >= ca.if_else(prev != 0, 0.5, 1) * least[c]
        # (and a correction starts within trust_window samples of the entry: a reconstruction
        # that drifts away from the measurement long after, e.g. an angle whose observer
        # integrates a biased velocity named as the angle, is no fault the set saw)
        worth = worth * ca.logic_or(prev != 0, run[c] <= P_["trust_window"])
        # (a frozen reading is wrong at any size, and for as long as it stays frozen)
        worth = ca.logic_or(worth, frozen[c])
        target = trusted[c] * worth * ca.fmin(ca.fmax(wanted, -bound[c]), bound[c])
        shrink = ca.logic_and(ca.fabs(target) <= ca.fabs(prev), target * prev >= 0)
        new = ca.if_else(shrink, target, prev + ca.fmin(ca.fmax(target - prev, -rate[c]), rate[c]))
        # a correction whose trust goes while its channel is still judged faulty fades out
        # (correction_fade per sample) instead of stepping to the raw measurement, which may be
        # far off (a stuck angle): that step is one the loop may not survive. It is dropped at
        # once when the channel leaves the set or its fault ends (the measurement is good)
        fading = (target == 0) * (prev != 0) * faulty[c] * (1 - ended[c])
        # (with every reading frozen nothing is measured: a dead bus. The observers then run on
        # the model and the torque alone, and their estimates replace the held readings in full,
        # however far the arm has moved from them)
        corr.append(ca.if_else(blind, wanted, ca.if_else(fading, P_["correction_fade"] * prev, new)))
    z_next = ca.vertcat(k + 1, t, zin, *[ca.vertcat(xj, ca.vec(Pj)) for xj, Pj in post],
                        *e_new, *r_new, *nu_new, *ze_new, *g_new, st["correction"], *corr, *zest, *DF, *C,
                        tau, st["tau1"], rough, *faulty, *run, *peak, *sharp, *trusted, *repeats, *unreliable,
                        stable, T, sum(DF), alarm, sensor, alarm_run, reported)
    z_next = _select(fresh, z_next, zs)

    # outputs read the (updated) discrete state; zhat needs the current input
    st = _unpack(zs)
    T_lim, Q_lim = limits(alpha)
    # the correction applied: this sample's; when it has just been dropped, the last one once
    # more if it still brings the measurement closer to the estimate (not when the fault has
    # ended: the measurement agrees with the estimate again). An update that loses the trust on
    # one wild sample then shows no jump back to raw z: a master that reads the outputs before
    # it sets the inputs (a Jacobi master exchanging faster than Ts) evaluates the update at
    # the instant on a stale sample, and the controller would see that for one exchange step
    c0, c1, zest_k = st["correction"], st["correction_prev"], st["zest"]
    applied = [ca.if_else(c0[j] != 0, c0[j], ca.if_else(
        ca.fabs(zin[j] + c1[j] - zest_k[j]) < ca.fabs(zin[j] - zest_k[j]), c1[j], 0))
        for j in range(NZ)]
    # (a non-finite reading is never passed on while accommodating: its estimate replaces it
    # when trusted, else its last finite reading)
    # (and only while a fault is reported: zhat is z whenever alarm is false, whatever n_alarm)
    shown = st["reported"]
    zhat = [ca.if_else(P_["accommodate"] > 0.5, zin[j] + shown * applied[j], z_raw[j]) for j in range(NZ)]
    y = ca.vertcat(shown, shown * st["sensor"], st["T"], T_lim, st["Q"], Q_lim, st["DF"], *zhat,
                   shown * st["faulty"])

    functions = make_functions(t, x, zs, u, p, y=y, z_next=z_next,
                               z0=ca.DM([v.start for v in discrete]))
    return Block(name="fdi_model",
                 description="model-based sensor FDI: bank of observers on the CasADi arm model "
                             "(torque balance with estimated disturbance and torque lag, "
                             "constant-jerk kinematics), set-valued isolation, guarded "
                             "accommodation",
                 parameters=parameters, inputs=inputs, outputs=outputs,
                 discrete_states=discrete, sample_period="Ts", checks=_checks(p, P_),
                 **functions)


def analytic_residuals() -> ca.Function:
    """Instantaneous analytic-redundancy residuals between two consecutive samples.

    ``r(z_prev, z, tau, d, Ts, model) -> [r_tau(2), r_dq(2), r_q(2)]`` with
    ``model = [m1, m2, l1, l2, g]``:

    - torque balance ``r_tau = tau + d - M(q) q'' - C(q, q') q' - G(q)`` at sample k;
    - velocity consistency ``r_dq = q'(k) - q'(k-1) - Ts (q''(k) + q''(k-1)) / 2``;
    - position consistency ``r_q = q(k) - q(k-1) - Ts (q'(k) + q'(k-1)) / 2
      + Ts^2 (q''(k) - q''(k-1)) / 12`` (the corrected trapezoid rule).

    All are zero to rounding on noise-free data whose acceleration varies
    linearly over the interval; the observers of :func:`fdi_model_block`
    use the same relations (torque balance as a pseudo-measurement, the
    kinematics as their constant-jerk process model), with memory.
    """
    z0, z1 = ca.SX.sym("z_prev", NZ), ca.SX.sym("z", NZ)
    tau, d, Ts, model = ca.SX.sym("tau", 2), ca.SX.sym("d", 2), ca.SX.sym("Ts"), ca.SX.sym("model", 5)
    q0, dq0, a0 = z0[0:2], z0[2:4], z0[4:6]
    q1, dq1, a1 = z1[0:2], z1[2:4], z1[4:6]
    r_tau = tau + d - arm.inverse_dynamics(q1, dq1, a1, *ca.vertsplit(model))
    r_dq = dq1 - dq0 - Ts * (a1 + a0) / 2
    r_q = q1 - q0 - Ts * (dq1 + dq0) / 2 + Ts**2 * (a1 - a0) / 12
    return ca.Function("analytic_residuals", [z0, z1, tau, d, Ts, model],
                       [ca.vertcat(r_tau, r_dq, r_q)],
                       ["z_prev", "z", "tau", "d", "Ts", "model"], ["r"])


def parameter_vector(block, params=None):
    """Default parameter vector of ``block`` with ``{name: value}`` overrides."""
    p = np.array(block.default_vector("p"))
    for name, value in (params or {}).items():
        p[block.index("p", name)] = value
    return p


def run(block, Z, TAU, params=None, Ts=SAMPLE_PERIOD, timing="gauss-seidel", states=()):
    """Evaluate the detector block over ``R`` sampled runs at once (numpy in, numpy out).

    The discrete update and the outputs are called as the FMU wrapper calls
    them at each sample instant under a master ``timing``:

    ``"gauss-seidel"``
        the inputs of sample ``k`` are set before the outputs are read: the
        outputs at ``k`` read ``update(state_{k-1}, u_k)``, which is committed;
    ``"jacobi"``
        the outputs at ``k`` are read before the master sets the new inputs,
        so they are computed from ``update(state_{k-1}, u_{k-1})`` (the last
        sample, seen again), while ``update(state_{k-1}, u_k)`` is committed.

    Parameters
    ----------
    block : Block
        :func:`fdi_model_block` (or any block with the same ports).
    Z : ndarray, shape (R, n, 6)
        Measured channels at the sample instants.
    TAU : ndarray, shape (n, 2) or (R, n, 2)
        Commanded torque at the sample instants.
    params : dict, optional
        Parameter overrides ``{name: value}``.
    Ts : float
    timing : {"gauss-seidel", "jacobi"}
    states : sequence of str
        Discrete states to return as well (their names, e.g. ``"nu[1]"``): the
        committed state after each sample, under ``"states"``.

    Returns
    -------
    dict
        ``alarm`` (bool), ``sensor`` (int), ``T``, ``Q`` of shape (R, n);
        ``DF``, ``zhat`` of shape (R, n, 6), ``faulty`` (bool, R x n x 6) if the
        block has it; ``T_limit``, ``Q_limit`` (floats); ``states``
        ``{name: (R, n)}`` if asked for.
    """
    if timing not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"timing must be 'gauss-seidel' or 'jacobi', not {timing!r}")
    Z = np.asarray(Z, float)
    R, n, _ = Z.shape
    TAU = np.broadcast_to(np.asarray(TAU, float), (R, n, 2))
    p = parameter_vector(block, params)
    upd, outf = block.update.map(R), block.outputs_function.map(R)
    nz, nu = len(block.discrete_states), len(block.inputs)
    zs = np.tile(np.array(block.initial(0, [], np.zeros(nz), np.zeros(nu), p)[1]), (1, R))
    ys = np.empty((n, len(block.outputs), R))
    empty = ca.DM(0, R)
    u_prev = None
    names = [v.name for v in block.discrete_states]
    rows = [names.index(name) for name in states]
    kept = np.empty((n, len(rows), R))
    for k in range(n):
        u = np.vstack([Z[:, k, :].T, TAU[:, k, :].T])
        u_read = u if timing == "gauss-seidel" or u_prev is None else u_prev
        z_read = upd(k * Ts, empty, zs, u_read, p)
        ys[k] = np.array(outf(k * Ts, empty, z_read, u_read, p))
        zs = z_read if u_read is u else upd(k * Ts, empty, zs, u, p)
        if rows:
            kept[k] = np.array(zs)[rows]
        u_prev = u
    ys = ys.transpose(2, 0, 1)
    col = {v.name: i for i, v in enumerate(block.outputs)}
    out = {"alarm": ys[:, :, col["alarm"]] > 0.5,
           "sensor": ys[:, :, col["sensor"]].round().astype(int),
           "T": ys[:, :, col["T"]], "Q": ys[:, :, col["Q"]],
           "T_limit": float(ys[0, 0, col["T_limit"]]), "Q_limit": float(ys[0, 0, col["Q_limit"]]),
           "DF": ys[:, :, col["DF[1]"]:col["DF[1]"] + NZ],
           "zhat": ys[:, :, col["zhat[1]"]:col["zhat[1]"] + NZ]}
    if "faulty[1]" in col:
        out["faulty"] = ys[:, :, col["faulty[1]"]:col["faulty[1]"] + NZ] > 0.5
    if rows:
        out["states"] = {name: kept[:, i, :].T for i, name in enumerate(states)}
    return out


#: Columns calibrate_fdi_model reads from each record.
Z_COLUMNS = tuple(f"sensors.z[{i}]" for i in range(1, NZ + 1))
TAU_COLUMNS = ("controller.tau[1]", "controller.tau[2]")


def _sampled(record, index, Ts):
    """Columns ``z`` (n x 6) and ``tau`` (n x 2) of one record at the sample instants."""
    for name in ("time",) + Z_COLUMNS + TAU_COLUMNS:
        try:
            record[name]
        except (KeyError, ValueError, IndexError):
            raise CalibrationError(
                f"fdi_model calibration: record {index} has no column {name!r}; record the "
                f"sensors' z[1..6] and the controller's tau[1..2] (fault-free runs)") from None
    t = np.asarray(record["time"], float)
    # keep rows at sample instants only (results may be recorded every communication step)
    phase = np.abs(t / Ts - np.round(t / Ts))
    rows = phase < 1e-6
    if rows.sum() < 2:
        raise CalibrationError(
            f"fdi_model calibration: record {index} has {rows.sum()} rows at multiples of "
            f"Ts = {Ts} s; record at least every Ts")
    z = np.column_stack([np.asarray(record[c], float)[rows] for c in Z_COLUMNS])
    tau = np.column_stack([np.asarray(record[c], float)[rows] for c in TAU_COLUMNS])
    return z, tau


#: Start of the calibrated window (s): the start-up transient of the nn scenario (95 % of the
#: desired state), which ``fit-fdi`` and ``evaluate`` leave out too.
CALIBRATION_SKIP = 0.5


def calibrate_fdi_model(records, base=None, skip=CALIBRATION_SKIP) -> dict:
    """Calibrate the residual scales of fdi_model on fault-free records.

    Runs the detector (with ``base`` parameters) over each record, first with
    unit scales, and sets ``scale[j]`` to the RMS of channel ``j``'s
    normalised residual ``nu_j`` over the samples at ``t >= skip``; then, with
    those scales, ``scale_e[j]`` to the RMS of its normalised EWMA. Both
    tests of the decision function then have unit variance in nominal
    operation, and the chi-square limit at ``alpha`` holds as stated for
    Gaussian residuals (the observers' covariances do not know the
    unmodelled effects: the torque sampled at 10 ms, the plant's own
    transients, and the estimation error's correlation in time, which the
    EWMA's variance treats as not averaged at all).

    Parameters
    ----------
    records : sequence of mappings
        Fault-free runs, each with columns ``time``, ``sensors.z[1..6]`` and
        ``controller.tau[1..2]`` (dicts of arrays, numpy structured arrays or
        DataFrames), sampled every ``Ts`` (finer rows are subsampled).
    base : dict, optional
        Detector parameters to calibrate for (``Ts``, ``sigma[j]``, ``lambda``...).
    skip : float
        Leave out the samples before this time (s); at least one sample must remain.

    Returns
    -------
    dict
        ``{"scale[j]": value, "scale_e[j]": value}`` for j = 1..6, ready for an
        .ssv parameter set.

    Raises
    ------
    CalibrationError
        No records, a record without a needed column, or too few samples.
    """
    base = dict(base or {})
    block = fdi_model_block()
    p = parameter_vector(block, base)
    Ts = float(p[block.index("p", "Ts")])
    n_skip = max(int(p[block.index("p", "n_warmup")]), int(math.ceil(skip / Ts - 1e-9)))
    if not records:
        raise CalibrationError("fdi_model calibration: no records given; pass fault-free runs")
    data = []
    for i, record in enumerate(records):
        z, tau = _sampled(record, i, Ts)
        if len(z) <= n_skip:
            raise CalibrationError(
                f"fdi_model calibration: record {i} has {len(z)} samples, needs more than "
                f"{n_skip} (the start-up window skip = {skip:g} s is left out); record longer "
                "fault-free runs")
        data.append((z, tau))

    def rms(name, params):
        names = [f"{name}[{j}]" for j in range(1, NZ + 1)]
        sums, count = np.zeros(NZ), 0
        for z, tau in data:
            st = run(block, z[None], tau[None], params, Ts, states=names)["states"]
            sums += [np.sum(st[n][0, n_skip:] ** 2) for n in names]
            count += len(z) - n_skip
        return np.sqrt(sums / count)

    unit = {**base, **{f"{k}[{j}]": 1.0 for k in ("scale", "scale_e") for j in range(1, NZ + 1)}}
    scale = rms("nu", unit)
    scaled = {**unit, **{f"scale[{j + 1}]": float(scale[j]) for j in range(NZ)}}
    scale_e = rms("ze", scaled)
    return {**{f"scale[{j + 1}]": float(scale[j]) for j in range(NZ)},
            **{f"scale_e[{j + 1}]": float(scale_e[j]) for j in range(NZ)}}
