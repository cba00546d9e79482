"""Linear-motor stage (spec §1): m dv/dt = Kf sat(u + u_dist) - F_fric + d0 + F_ext + F_cog(x) + F_noise.

Friction is either Coulomb–viscous, F_fric = B v + Fsc S_f(v) (2.1), or LuGre (5.5)–(5.7),
F_fric = sigma0 z + sigma1 dz/dt + alpha2 v with dz/dt = v - |v| z / g(v).

Integration: classical RK4 with the input held over the communication step (ZOH). The number of
sub-steps is ``substeps`` (10 by default) or more: it is raised, per communication step, so that the
sub-step times the fastest local rate (Coulomb slope Fsc S_f'(0)/m, bristle rate |v|/g(v)) stays below
0.25, which keeps LuGre with physical bristle stiffness (sigma0 ~ 1e5 N/m) stable at 0.4 ms. The |v|
kink of the LuGre bristle dynamics makes RK4 locally low-order where the velocity changes sign, so a
sub-step whose stage velocities straddle zero is redone as ``reversal_refine`` (8) shorter ones: the
accuracy of uniform sub-steps several times finer at a fraction of their cost (the measurements are in
``docs/decisions.md``). The loops are in :mod:`fmus.plant.rk4`, compiled with Cython at build time.

Sensor (§1.4): x_meas = q round((x + n)/q), n ~ N(0, noise_std^2) seeded; q = 0 gives an ideal sensor.
"""
from __future__ import annotations

import math
import random

from fmus.common.contract import Block, Param, ParameterError, Port
from fmus.common.state import Generator, Integer, Real, Vector
from fmus.common.friction import SF_GAIN, SF_K
from fmus.plant.rk4 import lugre_step as _lugre_step, rk4_cv as _rk4_cv, rk4_lugre as _rk4_lugre

_SF_SLOPE0 = 2.0 * SF_GAIN / math.pi
#: largest (sub-step x local rate) accepted before the sub-step count is raised
_MAX_RATE_STEP = 0.25
#: most sub-steps one communication step may take (about 0.3 s of computing)
_MAX_SUBSTEPS = 100_000
#: Gaussian draws made at a time (see LinearMotor._normal)
_DRAWS = 256


class LinearMotor(Block):
    """Reference plant of spec §1.5 by default (no load, Coulomb–viscous, 1 µm encoder)."""

    PARAMS = (
        Param("friction_model", "coulomb_viscous", description="friction model",
              choices=("coulomb_viscous", "lugre")),
        Param("m", 3.34, "kg", "moving mass (coil assembly + payload)", min=0.0, open_min=True, max=1e4),
        Param("Kf", 27.79, "N/V", "force constant (amplifier input voltage to force)", min=0.0, open_min=True,
              max=1e5),
        Param("B", 49.63, "N.s/m", "viscous friction coefficient (Coulomb–viscous model)", min=0.0, max=1e6),
        Param("Fsc", 7.615, "N", "Coulomb friction level (Coulomb–viscous model)", min=0.0, max=1e5),
        Param("d0", -1.536, "N", "constant force disturbance (canonical + sign, spec §0.3)", min=-1e5, max=1e5),
        Param("u_max", 10.0, "V", "hardware voltage range of the amplifier input", min=0.0, open_min=True,
              max=1e4),
        Param("encoder_resolution", 1e-6, "m", "encoder quantum q; 0 = unquantized", min=0.0, max=1e-2),
        Param("noise_std", 0.0, "m", "std of white position-measurement noise (before quantization)",
              min=0.0, max=1e-2),
        Param("force_noise_std", 0.0, "N", "std of a white force disturbance held over each step",
              min=0.0, max=1e5),
        Param("noise_seed", 0, "", "seed of the measurement- and force-noise generator", min=0, max=2**31 - 1),
        Param("cogging_amplitude", 0.0, "N", "amplitude A_c of the cogging/ripple force A_c sin(2 pi x/lambda_c)",
              min=0.0, max=1e5),
        Param("cogging_period", 0.03, "m", "spatial period lambda_c of the cogging/ripple force",
              min=0.0, open_min=True, max=1e3),
        Param("sigma0", 1e5, "N/m", "LuGre bristle stiffness", min=0.0, open_min=True, max=1e10),
        Param("sigma1", 500.0, "N.s/m", "LuGre bristle damping", min=0.0, max=1e8),
        Param("alpha2", 49.63, "N.s/m", "LuGre viscous coefficient", min=0.0, max=1e6),
        Param("alpha0", 7.615e-5, "m", "LuGre Coulomb level / sigma0", min=0.0, open_min=True, max=10.0),
        Param("alpha1", 3.8e-5, "m", "LuGre stiction excess / sigma0", min=0.0, max=10.0),
        Param("v_s", 0.01, "m/s", "LuGre Stribeck velocity", min=0.0, open_min=True, max=100.0),
        Param("substeps", 0, "", "minimum RK4 sub-steps per communication step; 0 = automatic (10)",
              min=0, max=100000),
        Param("reversal_refine", 8, "", "LuGre: a sub-step across which the velocity changes sign is redone "
              "as this many shorter ones (1 = never)", min=1, max=1000),
        Param("x0", 0.0, "m", "initial position", min=-100.0, max=100.0),
        Param("v0", 0.0, "m/s", "initial velocity", min=-100.0, max=100.0),
        Param("z0", 0.0, "m", "initial LuGre bristle deflection", min=-10.0, max=10.0),
    )
    INPUTS = (
        Port("u", "V", "amplifier input voltage demanded by the controller"),
        Port("u_dist", "V", "voltage disturbance added before the amplifier limit (spec §1.3)"),
        Port("F_ext", "N", "external force on the stage"),
    )
    OUTPUTS = (
        Port("x_meas", "m", "encoder position measurement"),
        Port("x", "m", "true position"),
        Port("v", "m/s", "true velocity"),
        Port("a", "m/s2", "true acceleration"),
        Port("F_fric", "N", "friction force"),
        Port("z", "m", "LuGre bristle deflection (0 for Coulomb–viscous)"),
        Port("u_amp", "V", "voltage actually applied after the amplifier limit"),
    )
    FEEDTHROUGH = False
    # the noise generator and its unread draws; the rest (kernel constants, the sub-step count per step
    # size, a cache) follows from the parameters
    STATE = {"_rng": Generator(), "_zbuf": Vector(), "_zi": Integer(0, _DRAWS), "_f_noise": Real(),
             "substeps_taken": Integer(0, 2**62)}

    def validate(self, p: dict) -> None:
        zmax = p["alpha0"] + p["alpha1"]
        if p["friction_model"] == "lugre" and abs(p["z0"]) > zmax:
            raise ParameterError("z0", p["z0"], f"|z0| <= alpha0 + alpha1 = {zmax:g} m (bristle bound, spec §1.6)")

    def output_bounds(self) -> dict[str, tuple[float, float]]:
        u_max = self.cfg.u_max
        return {"u_amp": (-u_max, u_max)}

    def initialize(self, t0: float) -> None:
        c = self.cfg
        self._rng = random.Random(c.noise_seed)
        # as if a buffer had just been used up: the first draw fills it (a fixed length for the state)
        self._zbuf, self._zi = [0.0] * _DRAWS, _DRAWS
        self._lugre = c.friction_model == "lugre"
        self.x, self.v, self.z = c.x0, c.v0, (c.z0 if self._lugre else 0.0)
        self._f_noise = 0.0
        self._n_for_h, self._n_cv = None, 0
        self.substeps_taken = 0  # last step's RK4 sub-steps (diagnostic: refinement at reversals)
        # the constants step() reads, in one tuple (one attribute load instead of one per constant)
        self._consts = (c.u_max, c.Kf, c.d0, c.encoder_resolution, c.force_noise_std)
        # the kernels' constant arguments (typed C doubles in the compiled kernels)
        if self._lugre:
            self._kargs = tuple(map(float, (c.m, c.cogging_amplitude, c.cogging_period, c.v_s, c.alpha0,
                                            c.alpha1, c.sigma0, c.sigma1, c.alpha2)))
            # minimum sub-steps, refinement, and the pre-sliding rates the bristle rate is held against
            self._lugre_n = (c.substeps or 10, c.reversal_refine,
                             max((c.sigma1 + c.alpha2) / c.m, math.sqrt(c.sigma0 / c.m)))
        else:
            self._kargs = tuple(map(float, (c.m, c.cogging_amplitude, c.cogging_period, c.B, c.Fsc * SF_K,
                                            c.Fsc)))
        self._publish()

    # -- dynamics -----------------------------------------------------------------------------------
    def _local_rate(self) -> float:
        c = self.cfg
        if self._lugre:
            v = self.v
            r = v / c.v_s
            g = c.alpha0 + c.alpha1 * math.exp(-r * r)
            # bristle rate while sliding; damping and stiffness of the pre-sliding oscillation
            return max(abs(v) / g, (c.sigma1 + c.alpha2) / c.m, math.sqrt(c.sigma0 / c.m))
        return max(c.Fsc * _SF_SLOPE0 / c.m, c.B / c.m)

    def _checked_substeps(self, n: int, h: float) -> int:
        if n > _MAX_SUBSTEPS:  # refuse (before any state change) rather than stall the host for hours
            raise ValueError(f"a step of h = {h!r} s needs {n} RK4 sub-steps, more than {_MAX_SUBSTEPS}, "
                             f"for the fastest local rate {self._local_rate():.3g} 1/s; shorten the step "
                             "or use less stiff parameters (m, B, Fsc, sigma0, sigma1)")
        return n

    def step(self, t: float, h: float) -> None:
        c = self.cfg
        u_max, Kf, d0, q, f_std = self._consts
        ua = self.u + self.u_dist
        if ua > u_max:
            ua = u_max
        elif ua < -u_max:
            ua = -u_max
        self.u_amp = ua
        if f_std:
            self._f_noise = 0.0 + self._normal() * f_std  # = self._rng.gauss(0.0, f_std)
        f_in = Kf * ua + d0 + self.F_ext + self._f_noise
        if self._lugre:
            n_min, refine, rate_min = self._lugre_n
            res = _lugre_step(h, n_min, refine, rate_min, _MAX_SUBSTEPS, self.x, self.v, self.z, f_in,
                              *self._kargs)
            if not res[5]:
                self._checked_substeps(int(res[0]), h)  # raises: nothing was integrated
            self.x, self.v, self.z, self.a, self.F_fric, self.substeps_taken = res
        else:
            if h != self._n_for_h:  # the Coulomb–viscous rate bound is constant: count once per step size
                n = c.substeps or 10
                need = math.ceil(h * self._local_rate() / _MAX_RATE_STEP)
                if need > n:
                    n = self._checked_substeps(need, h)
                self._n_for_h, self._n_cv = h, n
            n = self._n_cv
            self.x, self.v, self.a, self.F_fric = _rk4_cv(n, h / n, self.x, self.v, f_in, *self._kargs)
        xm = self.x
        if c.noise_std:
            xm += 0.0 + self._normal() * c.noise_std  # = self._rng.gauss(0.0, noise_std)
        self.x_meas = q * math.floor(xm / q + 0.5) if q > 0.0 else xm

    def _normal(self) -> float:
        """The next N(0, 1) draw of the seeded generator, in order. random.gauss costs ~0.4 µs a call, so
        draws are made 256 at a time; 0 + z s equals random.gauss(0, s) bit for bit (same stream)."""
        i = self._zi
        if i == len(self._zbuf):
            gauss = self._rng.gauss
            self._zbuf[:] = [gauss(0.0, 1.0) for _ in range(_DRAWS)]
            i = 0
        self._zi = i + 1
        return self._zbuf[i]

    def _publish(self) -> None:
        """Outputs at the initial state: the kernels with zero sub-steps give a and F_fric there (the
        friction and acceleration formulas exist once, in fmus.plant.rk4)."""
        c = self.cfg
        f_in = c.Kf * self.u_amp + c.d0 + self.F_ext
        if self._lugre:
            self.x, self.v, self.z, self.a, self.F_fric, _ = _rk4_lugre(0, 1, 1.0, self.x, self.v, self.z, f_in,
                                                                       *self._kargs)
        else:
            self.x, self.v, self.a, self.F_fric = _rk4_cv(0, 1.0, self.x, self.v, f_in, *self._kargs)
        xm = self.x
        if c.noise_std:
            xm += 0.0 + self._normal() * c.noise_std
        q = c.encoder_resolution
        self.x_meas = q * math.floor(xm / q + 0.5) if q > 0.0 else xm
