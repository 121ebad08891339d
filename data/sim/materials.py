"""Building materials at UWB channel 2 (3.9936 GHz): permittivity and conductivity.

Values follow ITU-R P.2040 (relative permittivity a*f^b, conductivity c*f^d, f in GHz) for
concrete, plasterboard (drywall), wood and glass; the human body uses muscle-like tissue values.
Metal is a perfect conductor: it reflects everything and lets nothing through.

From them, for a slab crossed over a path length ``d`` at normal incidence:

- excess delay  dtau = d (sqrt(eps_r) - 1) / c        (the wave is slower inside),
- loss [dB]     = alpha d + two interface losses,     alpha = 8.686 sigma eta0 / (2 sqrt(eps_r)),
- reflection    |Gamma| = |(1 - sqrt(eps_r)) / (1 + sqrt(eps_r))|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

C = 299_792_458.0  # speed of light [m/s]
CARRIER_HZ = 3.9936e9  # DW1000 channel 2
ETA0 = 376.730313  # impedance of free space [ohm]


@dataclass(frozen=True)
class Material:
    name: str
    eps_r: float  # relative permittivity
    sigma: float  # conductivity [S/m] at the carrier
    metal: bool = False

    @property
    def n(self) -> float:
        """Refractive index."""
        return float(np.sqrt(self.eps_r))

    @property
    def attenuation_db_per_m(self) -> float:
        if self.metal:
            return np.inf
        return float(8.686 * self.sigma * ETA0 / (2.0 * self.n))

    @property
    def reflection(self) -> float:
        """Signed normal-incidence reflection coefficient of the field (metal: -1)."""
        if self.metal:
            return -1.0
        return float((1.0 - self.n) / (1.0 + self.n))

    @property
    def interface_loss_db(self) -> float:
        """Loss of entering and leaving a slab (two interfaces), in dB of power."""
        if self.metal:
            return np.inf
        return float(-2.0 * 10.0 * np.log10(1.0 - self.reflection**2))

    def excess_delay_m(self, path_length_m: np.ndarray | float) -> np.ndarray | float:
        """Extra distance a range measures after crossing this material over ``path_length_m``."""
        return path_length_m * (self.n - 1.0)

    def loss_db(self, path_length_m: np.ndarray | float) -> np.ndarray | float:
        return self.attenuation_db_per_m * path_length_m + self.interface_loss_db


def _itu(name: str, a: float, b: float, c: float, d: float, f_ghz: float = CARRIER_HZ / 1e9) -> Material:
    return Material(name, eps_r=a * f_ghz**b, sigma=c * f_ghz**d)


MATERIALS: dict[str, Material] = {
    "concrete": _itu("concrete", 5.24, 0.0, 0.0462, 0.7822),
    "drywall": _itu("drywall", 2.73, 0.0, 0.0085, 0.9395),
    "wood": _itu("wood", 1.99, 0.0, 0.0047, 1.0718),
    "glass": _itu("glass", 6.31, 0.0, 0.0036, 1.3394),
    "metal": Material("metal", eps_r=1.0, sigma=1e7, metal=True),
    # Tissue at 4 GHz (muscle-like): a body attenuates the direct path by tens of dB.
    "human": Material("human", eps_r=50.0, sigma=3.0),
}
