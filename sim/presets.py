"""Named sets of the physical errors that make a block land in the wrong cell.

- ideal: a perfect estimate and still air. Nothing is ever misplaced.
- lab: what the paper's indoor setup sees: a Lighthouse estimate a few millimetres off, which
  wanders, and the draught of a room. Tuned so that about one block in ten lands in the wrong
  19.05 mm cell, as in the paper's builds; bench/sim.py measures the rate.
- windy: the lab's estimate in a strong draught, with a load that swings.

Bitcraze gives the Lighthouse system's precision as sub-millimetre and its accuracy as a few
millimetres to a couple of centimetres depending on the base stations' placement; the lab's
figures sit inside that range.
"""

from __future__ import annotations

from llmdrone.sim.flight import Errors

PRESETS: dict[str, Errors] = {
    "ideal": Errors(),
    "lab": Errors(estimate_bias_m=0.004, estimate_noise_m=0.003, estimate_noise_tau_s=0.6, gust_n=0.002),
    "windy": Errors(estimate_bias_m=0.004, estimate_noise_m=0.003, estimate_noise_tau_s=0.6, gust_n=0.012),
}
DEFAULT_PRESET = "ideal"
