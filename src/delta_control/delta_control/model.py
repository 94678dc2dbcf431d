"""Physical parameters of the MERL delta robot (paper Table 1 and docs/model.md defaults)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray
import yaml

from delta_control.errors import check_fields, ParameterError

# Layout of DeltaParams.packed (used by the numba backend; derived terms at the end).
P_L0, P_L1, P_L2, P_L3, P_L4 = 0, 1, 2, 3, 4
P_M1, P_LC1, P_I1, P_M2, P_LC2, P_I2, P_MP, P_JM = 5, 6, 7, 8, 9, 10, 11, 12
P_D1, P_D2, P_D3 = 13, 14, 15
P_TAU_RATED, P_TAU_PEAK, P_G, P_A1, P_A0 = 16, 17, 18, 19, 20
P_ALPHA, P_BETA, P_GAMMA, P_KAPPA1, P_KAPPA2, P_M3 = 21, 22, 23, 24, 25, 26
P_SIZE = 27

_POSITIVE = ('l0', 'l1', 'l2', 'l3', 'l4', 'm1', 'm2', 'mp', 'lc1', 'lc2', 'tau_rated')
_NON_NEGATIVE = ('I1', 'I2', 'Jm', 'd1', 'd2', 'd3', 'g')


@dataclasses.dataclass(frozen=True)
class DeltaParams:
    """Geometry, mass properties, friction and limits of the delta robot (SI units).

    Frame ``delta_base``: origin at the base centre, z axis pointing DOWN, arm 1 along +y.
    Masses and friction are assumptions (docs/model.md); the geometry is the paper's Table 1.
    The defaults of ``I1`` and ``I2`` are the thin-rod values ``m1 l1^2/12`` and
    ``m2 l2^2/12`` for the default masses; they are not recomputed when a mass changes.
    """

    l0: float = 0.165
    """Base radius, servo axis to base centre (m)."""
    l1: float = 0.2
    """Proximal link length (m)."""
    l2: float = 0.4
    """Distal link length (m)."""
    l3: float = 0.0562
    """Wrist flange width, flange centre to distal joint line (m)."""
    l4: float = 0.075
    """Gripper height, flange to gripper centre, along +z (down) (m)."""
    m1: float = 0.40
    """Proximal link mass (kg)."""
    lc1: float = 0.10
    """Distance from the servo axis to the proximal link centre of mass (m)."""
    I1: float = 0.40 * 0.2 ** 2 / 12.0
    """Proximal link inertia about its centre of mass (kg m^2)."""
    m2: float = 0.10
    """Mass of the two parallel distal rods of one arm, lumped (kg)."""
    lc2: float = 0.20
    """Distance from the elbow to the distal rods' centre of mass (m)."""
    I2: float = 0.10 * 0.4 ** 2 / 12.0
    """Distal rods' inertia about their centre of mass, perpendicular axis (kg m^2)."""
    mp: float = 0.60
    """Wrist flange plus gripper mass (kg), split as mp/3 at each arm's end."""
    Jm: float = 1.26e-4
    """Servo rotor inertia (kg m^2)."""
    d1: float = 1e-3
    """Viscous damping of the servo joint (N m s/rad)."""
    d2: float = 1e-4
    """Viscous damping of the first universal-joint angle (N m s/rad)."""
    d3: float = 1e-4
    """Viscous damping of the second universal-joint angle (N m s/rad)."""
    tau_rated: float = 2.4
    """Servo rated torque (N m)."""
    tau_peak: float = 7.2
    """Servo peak torque, the saturation limit (N m)."""
    g: float = 9.81
    """Gravity acceleration along +z of delta_base (m/s^2)."""
    a1: float = 100.0
    """Baumgarte velocity gain alpha_1 of paper eq. 2c (1/s)."""
    a0: float = 2500.0
    """Baumgarte position gain alpha_0 of paper eq. 2c (1/s^2)."""

    def __post_init__(self) -> None:
        """Validate every field and cache the packed array for the fast backend."""
        check_fields(self, _POSITIVE, _NON_NEGATIVE)
        if self.a1 <= 0.0:
            raise ParameterError(
                'a1', self.a1, 's^2 + a1 s + a0 must be Hurwitz, which needs a1 > 0')
        if self.a0 <= 0.0:
            raise ParameterError(
                'a0', self.a0, 's^2 + a1 s + a0 must be Hurwitz, which needs a0 > 0')
        if self.tau_peak < self.tau_rated:
            raise ParameterError(
                'tau_peak', self.tau_peak, f'must be >= tau_rated={self.tau_rated}')
        packed = np.zeros(P_SIZE)
        for i, f in enumerate(dataclasses.fields(self)):
            packed[i] = getattr(self, f.name)
        packed[P_ALPHA] = self.alpha
        packed[P_BETA] = self.beta
        packed[P_GAMMA] = self.gamma
        packed[P_KAPPA1] = self.kappa1
        packed[P_KAPPA2] = self.kappa2
        packed[P_M3] = self.m3
        packed.setflags(write=False)
        object.__setattr__(self, '_packed', packed)

    @property
    def packed(self) -> NDArray[np.float64]:
        """Read-only float array of the fields (declaration order) then derived terms."""
        packed: NDArray[np.float64] = self.__dict__['_packed']
        return packed

    @property
    def m3(self) -> float:
        """Share of the platform mass carried at one arm's end, mp/3 (kg)."""
        return self.mp / 3.0

    @property
    def alpha(self) -> float:
        """Servo-axis inertia term alpha of M_arm (kg m^2)."""
        return (self.Jm + self.I1 + self.m1 * self.lc1 ** 2
                + (self.m2 + self.m3) * self.l1 ** 2)

    @property
    def beta(self) -> float:
        """Proximal/distal coupling term beta of M_arm (kg m^2)."""
        return self.l1 * (self.m2 * self.lc2 + self.m3 * self.l2)

    @property
    def gamma(self) -> float:
        """Distal inertia term gamma of M_arm (kg m^2)."""
        return self.I2 + self.m2 * self.lc2 ** 2 + self.m3 * self.l2 ** 2

    @property
    def kappa1(self) -> float:
        """Gravity moment coefficient of the servo angle (N m)."""
        return self.g * (self.m1 * self.lc1 + (self.m2 + self.m3) * self.l1)

    @property
    def kappa2(self) -> float:
        """Gravity moment coefficient of the distal rod (N m)."""
        return self.g * (self.m2 * self.lc2 + self.m3 * self.l2)

    def to_dict(self) -> dict[str, float]:
        """Return the fields as a plain dict (field name to float)."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Return the accepted parameter names in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DeltaParams:
        """Build parameters from a mapping; missing keys keep defaults, unknown keys raise."""
        if not isinstance(data, Mapping):
            raise ParameterError('<root>', data, 'expected a mapping of parameter names')
        known = set(cls.field_names())
        for key in data:
            if key not in known:
                raise ParameterError(
                    str(key), data[key], f'unknown parameter (known: {", ".join(sorted(known))})')
        return cls(**{str(k): v for k, v in data.items()})

    @classmethod
    def from_yaml(cls, path: str | Path) -> DeltaParams:
        """Load parameters from a YAML file holding a flat mapping (empty file: defaults)."""
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
        if data is None:
            data = {}
        return cls.from_dict(data)

    def to_yaml(self, path: str | Path) -> None:
        """Write the parameters to a YAML file that from_yaml reads back exactly."""
        with open(path, 'w', encoding='utf-8') as stream:
            yaml.safe_dump(self.to_dict(), stream, sort_keys=False)
