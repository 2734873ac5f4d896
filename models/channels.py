"""The measured channels and the paper's time base: one home for the constants every block,
detector and workflow shares.

The sensors block measures six channels, ``z = [q1, q2, q1', q2', q1'', q2'']``
(docs/blocks.md, *sensors*); detectors read them in the same order. The
paper samples one lap of its path (2 pi s) every 10 ms: n = 628 samples,
``k = 0 .. 627``.

Names
-----
:data:`CHANNELS` is always the tuple of signal names (never a count);
:data:`N_CHANNELS` is the count.
"""
from __future__ import annotations

#: The measured signals, in ``z`` order (the names of the sensors block's true inputs).
CHANNELS = ("q[1]", "q[2]", "dq[1]", "dq[2]", "ddq[1]", "ddq[2]")
#: Number of measured channels (``len(CHANNELS)``).
N_CHANNELS = len(CHANNELS)
#: Joint (0-based) whose coordinate each channel measures.
JOINT = tuple(int(name[name.index("[") + 1:-1]) - 1 for name in CHANNELS)
#: Time-derivative order of each channel's coordinate (0 angle, 1 velocity, 2 acceleration).
ORDER = tuple(name.count("d") for name in CHANNELS)
#: SI unit of each channel.
UNITS = ("rad", "rad", "rad/s", "rad/s", "rad/s2", "rad/s2")
#: Default noise standard deviation of each channel, in its unit.
SIGMA_DEFAULT = (1e-3, 1e-3, 5e-3, 5e-3, 5e-2, 5e-2)
#: Sample period of the sensors and the detectors (s): the paper's 10 ms.
SAMPLE_PERIOD = 0.01
#: Samples in one lap of the paper's path.
LAP_SAMPLES = 628
#: One lap (s): 628 samples at 10 ms (the path takes 2 pi s; runs stop at 6.28 s).
LAP = 6.28

__all__ = ["CHANNELS", "N_CHANNELS", "JOINT", "ORDER", "UNITS", "SIGMA_DEFAULT", "SAMPLE_PERIOD", "LAP_SAMPLES", "LAP"]
