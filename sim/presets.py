"""Named sets of the physical errors that make a block land in the wrong cell.

- ideal: a perfect estimate and still air. Nothing is ever misplaced.
- lab: what the paper's indoor setup sees: a Lighthouse estimate off by a bias of 1.5 mm (per
  axis, drawn at each take-off) and a slowly wandering error of 2.3 mm (time constant 1 s), and
  a room draught of 1.5 mN on the 30 g drone (time constant 1 s; the controller's position
  stiffness is about 0.25 N/m, so it moves the drone a few millimetres). Tuned so that about one
  block in ten lands in the wrong 19.05 mm cell, as in the paper's builds.
- windy: the lab's estimate in a draught twice as strong.

Measured by bench/sim.py (paper profile, 100 actions per preset, 5 blocks per take-off, every
other cell of the pad), misplaced of placed, and the actions that failed because the hanging
magnet caught no block in three tries:

    preset  seed 1             seed 2             landing error, seed 1 (median, p90)
    ideal   0/100  (0 failed)  0/100  (0 failed)   0.6 mm,  0.8 mm
    lab     9/98   (2 failed)  8/96   (4 failed)   5.3 mm, 10.5 mm
    windy   28/78 (22 failed)  36/81 (19 failed)   9.4 mm, 15.3 mm

That was the flat pad. With blocks side by side on the paper's pad of humps (`--cells touching`,
50 actions, seed 1), lab misplaced 9 of 50 and windy 16 of 38; bench/README.md has the
whole table. The errors here stay as they are: they follow Bitcraze's figures, and what the pad
does with them is the pad's.

Bitcraze gives the Lighthouse system's precision as sub-millimetre and its accuracy as a few
millimetres to a couple of centimetres depending on the base stations' placement; the lab's
figures sit inside that range. By our estimate of a Crazyflie's rotor drag, a draught of a few
tenths of a metre per second pushes it with a few mN.
"""

from __future__ import annotations

from dataclasses import replace

from llmdrone.sim.flight import Errors

_LAB_ESTIMATE = Errors(estimate_bias_m=0.0015, estimate_noise_m=0.0023, estimate_noise_tau_s=1.0)

PRESETS: dict[str, Errors] = {
    "ideal": Errors(),
    "lab": replace(_LAB_ESTIMATE, gust_n=0.0015, gust_tau_s=1.0),
    "windy": replace(_LAB_ESTIMATE, gust_n=0.003, gust_tau_s=1.0),
}
DEFAULT_PRESET = "ideal"
