"""Thrusters and thruster allocation.

A thruster T is a frame of the vehicle body whose +x axis is the direction of positive
thrust. Its propeller speed n (rad/s) follows the commanded speed with first-order dynamics
(time constant ``time_constant``, s), the command saturated at ``max_speed``; its thrust is
quadratic in speed, f = k n |n| with k = max_thrust / max_speed^2 (Fossen 2011, sec. 12.3;
Yoerger et al. 1990 for the first-order motor lag).

The allocation matrix B (6 x n, Fossen ordering [X Y Z K M N]) is derived from the thruster
frames of the model: column j is [d_j; p_j x d_j] with p_j and d_j the position and +x axis
of thruster j in the body frame, so tau = B f.

A :class:`ThrusterFault` stops a thruster at a given time (its motor unpowered: the speed
decays to zero); :func:`controllable` says whether the thrusters still available can
produce a set of DoF independently.

Not for: the vehicle controller (``control``) or hydrodynamic loads (``uvms.hydrodynamics``).
"""

import dataclasses

import numba
import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.config import param
from uvms.errors import AllocationError, ConfigError
from uvms.kernel_warmup import read_only


@dataclasses.dataclass
class ThrusterSpec:
    """One thruster: ``name``, position p_BT (m) and unit thrust direction d_B in the body
    frame, ``max_thrust`` (N, both ways), ``max_speed`` (rad/s), ``time_constant`` (s)."""

    name: str
    p_BT: np.ndarray
    d_B: np.ndarray
    max_thrust: float = 140.0
    max_speed: float = 157.0
    time_constant: float = 0.2

    @property
    def gain(self) -> float:
        """k in f = k n |n|, N/(rad/s)^2."""
        return self.max_thrust / self.max_speed**2


def thrusters_from_plant(plant, body, names, **kwargs) -> list[ThrusterSpec]:
    """Read thruster frames named ``thruster_<name>`` of ``body`` from a finalised plant."""
    specs = []
    for name in names:
        frame = plant.GetFrameByName(f"thruster_{name}", body.model_instance())
        X_BT = frame.GetFixedPoseInBodyFrame()
        if frame.body().index() != body.index():
            raise AllocationError(f"thruster_{name} is not attached to {body.name()}")
        specs.append(
            ThrusterSpec(
                name=name,
                p_BT=X_BT.translation().copy(),
                d_B=X_BT.rotation().matrix()[:, 0].copy(),
                **kwargs,
            )
        )
    return specs


@dataclasses.dataclass
class ThrusterFault:
    """Thruster ``name`` loses power at ``t_s`` (s): its speed decays to zero and stays."""

    # The thruster's name (uvms.plant.G500_THRUSTERS on the Girona 500).
    name: str = ""
    # When it loses power, in seconds.
    t_s: float = param(0.0, low=0.0, high=1e5)


def controllable(B: np.ndarray, available, dofs=(0, 1, 2, 5)) -> bool:
    """Whether the thrusters flagged in ``available`` (n, bool) can still produce the rows
    ``dofs`` of [X Y Z K M N] independently (rank of those rows of B over those columns)."""
    Bc = np.asarray(B)[np.ix_(list(dofs), np.flatnonzero(np.asarray(available, bool)))]
    return Bc.shape[1] > 0 and np.linalg.matrix_rank(Bc, tol=1e-6) == len(dofs)


def speed_for_thrust(f, gain, max_speed) -> np.ndarray:
    """Propeller speed (rad/s) giving thrust f (N) with f = gain n |n|, saturated at
    max_speed (per thruster)."""
    f = np.asarray(f, float)
    return np.clip(np.sign(f) * np.sqrt(np.abs(f) / gain), -max_speed, max_speed)


@numba.njit(cache=True)
def speed_step(n, f_cmd, gain, max_speed, unpowered, decay, out):
    """One step of the propeller speeds n (rad/s) towards the command's (``speed_for_thrust``
    of f_cmd, N; 0 where ``unpowered``), elementwise in numpy's order: the same numbers."""
    for i in range(n.shape[0]):
        f = f_cmd[i]
        s = 1.0 if f > 0.0 else (-1.0 if f < 0.0 else (0.0 if f == 0.0 else f))
        c = min(max(s * np.sqrt(abs(f) / gain[i]), -max_speed[i]), max_speed[i])
        if unpowered[i]:
            c = 0.0
        out[i] = c + (n[i] - c) * decay[i]


@numba.njit(cache=True)
def thrust_from_speed(n, gain, fraction, out):
    """Thrust (N) gain n |n| of speeds n (rad/s), times ``fraction``, in numpy's order."""
    for i in range(n.shape[0]):
        out[i] = gain[i] * n[i] * abs(n[i]) * fraction[i]


def allocation_matrix(specs: list[ThrusterSpec]) -> np.ndarray:
    """B (6 x n) with tau = B f; columns [d; p x d] (N per N, N m per N)."""
    return np.column_stack([np.concatenate([s.d_B, np.cross(s.p_BT, s.d_B)]) for s in specs])


# A thrust command at this fraction of the thruster's largest or more counts as saturated
# (the allocator scales a wanted wrench down to exactly the largest).
SATURATED = 0.999


class ThrusterAllocator:
    """Maps a wanted wrench on the controlled DoF to thruster forces within saturation.

    ``controlled`` lists the rows of [X Y Z K M N] to achieve (for the Girona 500:
    X, Y, Z, N and M = 0, so the heave pair shares the load without pitching). The
    least-squares solution f = B_c^+ tau_c is scaled down uniformly when a thruster would
    saturate, which keeps the direction of the wrench.
    """

    def __init__(self, specs: list[ThrusterSpec], controlled=(0, 1, 2, 4, 5)):
        self.specs = specs
        self.B = allocation_matrix(specs)
        self.controlled = list(controlled)
        Bc = self.B[self.controlled]
        if np.linalg.matrix_rank(Bc) < len(self.controlled):
            raise AllocationError(
                f"thrusters cannot produce the DoF {self.controlled}: rank "
                f"{np.linalg.matrix_rank(Bc)} < {len(self.controlled)}"
            )
        self.f_max = np.array([s.max_thrust for s in specs])
        self.reset()

    def reset(self) -> None:
        """Every thruster available again, the allocation as made."""
        self.available = np.ones(len(self.specs), bool)
        self._pinv = np.linalg.pinv(self.B[self.controlled])

    def set_available(self, available) -> bool:
        """Allocate over the thrusters flagged ``available`` only (the others get 0 N);
        returns whether the controlled DoF are still independent. When they are not, the
        allocation stays the least-squares best over what is left."""
        return self.set_thrust_fraction(np.asarray(available, bool).astype(float))

    def set_thrust_fraction(self, fraction) -> bool:
        """Allocate commands to thrusters that give ``fraction`` (n, 0 to 1) of their
        command's thrust: the wrench made is B diag(fraction) f, so a degraded thruster is
        commanded more and saturates sooner; 0: lost, as :meth:`set_available`."""
        fraction = np.clip(np.asarray(fraction, float), 0.0, 1.0)
        self.available = fraction > 0.0
        self._pinv = np.linalg.pinv(self.B[self.controlled] * fraction, rcond=1e-6)
        return controllable(self.B, self.available, self.controlled)

    def allocate(self, tau6: np.ndarray) -> tuple[np.ndarray, bool]:
        """Forces (N) for the wrench ``tau6`` (Fossen ordering, only controlled rows used);
        the flag says whether it was scaled down by saturation."""
        f = self._pinv @ np.asarray(tau6, float)[self.controlled]
        ratio = np.max(np.abs(f) / self.f_max)
        if ratio > 1.0:
            return f / ratio, True
        return f, False


class Thrusters(LeafSystem):
    """Drake system: thruster dynamics and their forces on the vehicle body.

    Input ``thrust_command`` (n, N). Outputs ``thrust`` (n, N, the thrust produced now) and
    ``wrench_B`` (6: their resultant on the body at its origin, in B, Drake's order: torque
    N m, then force N; ``uvms.hydrodynamics.HydrodynamicForces`` applies it). State: propeller
    speeds (rad/s), updated every ``time_step`` (s) with the exact discretisation of the
    first-order lag. ``thrust`` stands for the drives' speed feedback (what a real
    thruster controller reports), from which faults are detected
    (``control.thruster_monitor``). :meth:`set_faults` injects faults: a lost thruster
    (:class:`ThrusterFault`, or a ``uvms.faults.Fault`` of kind ``thruster_lost``) is
    unpowered and spins down; a degraded one (``thruster_degraded``) gives ``fraction`` of
    its speed's thrust from its time on.
    """

    def __init__(self, specs: list[ThrusterSpec], time_step: float):
        super().__init__()
        self._fault_t = np.full(len(specs), np.inf)  # s: when each thruster loses power
        self._degraded_t = np.full(len(specs), np.inf)  # s: when each thruster degrades
        self._fraction = np.ones(len(specs))  # the thrust left once degraded
        self._first_degraded_t = np.inf  # s: the first degradation's time
        self._ones = read_only(np.ones(len(specs)))  # fraction_at's answer before then
        self._specs = specs
        n = len(specs)
        self._k = np.array([s.gain for s in specs])
        self._n_max = np.array([s.max_speed for s in specs])
        self._decay = np.exp(-time_step / np.array([s.time_constant for s in specs]))
        B = allocation_matrix(specs)  # 6 x n: body wrench [f; tau] per N of thrust
        self._B_tau_f = np.ascontiguousarray(np.vstack([B[3:], B[:3]]))  # [tau; f] per N
        self._cmd = self.DeclareVectorInputPort("thrust_command", n)
        self._speed = self.DeclareDiscreteState(n)
        # compiled (or read from numba's cache) here, not in a timed run's first step
        z = read_only(np.zeros(n))  # the state as the context gives it
        for f in (np.zeros(n), z):  # the command input, by its source
            speed_step(z, f, self._k, self._n_max, np.zeros(n, bool), self._decay, np.zeros(n))
        thrust_from_speed(z, self._k, self._ones, np.zeros(n))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "thrust",
            n,
            self._calc_thrust,
            {self.discrete_state_ticket(self._speed), self.time_ticket()},
        )
        self.DeclareVectorOutputPort(
            "wrench_B",
            6,
            self._calc_wrench,
            {self.discrete_state_ticket(self._speed), self.time_ticket()},
        )

    def set_faults(self, faults: list) -> None:
        """Thrusters that lose power or degrade (by name) at their times; faults of other
        kinds are not the thrusters' and are left alone. Raises ConfigError on a name that
        is not a thruster of this vehicle."""
        names = [s.name for s in self._specs]
        self._fault_t[:], self._degraded_t[:], self._fraction[:] = np.inf, np.inf, 1.0
        for f in faults:
            kind = getattr(f, "kind", "thruster_lost")
            if kind not in ("thruster_lost", "thruster_degraded"):
                continue
            if f.name not in names:
                raise ConfigError(
                    f"thruster fault: no thruster '{f.name}' (known: {', '.join(names)})"
                )
            j = names.index(f.name)
            if kind == "thruster_lost":
                self._fault_t[j] = min(self._fault_t[j], float(f.t_s))
            else:
                self._degraded_t[j], self._fraction[j] = float(f.t_s), float(f.fraction)
        self._first_degraded_t = float(self._degraded_t.min())

    def fraction_at(self, t: float) -> np.ndarray:
        """The thrust each thruster gives at time t (s), as a fraction of its speed's."""
        if t < self._first_degraded_t:
            return self._ones
        return np.where(t >= self._degraded_t, self._fraction, 1.0)

    def speed_for_thrust(self, f: np.ndarray) -> np.ndarray:
        """Propeller speed (rad/s) giving thrust f (N), saturated at max_speed."""
        return speed_for_thrust(f, self._k, self._n_max)

    def _update(self, context, discrete_state):
        n = context.get_discrete_state(self._speed).value()
        speed_step(
            n, self._cmd.Eval(context), self._k, self._n_max,
            context.get_time() >= self._fault_t, self._decay,
            discrete_state.get_mutable_vector(self._speed).get_mutable_value(),
        )  # fmt: skip

    def _thrust_now(self, context) -> np.ndarray:
        """The thrust (n, N) each thruster gives now, from its speed and any degradation."""
        n = context.get_discrete_state(self._speed).value()
        f = np.empty(len(n))
        thrust_from_speed(n, self._k, self.fraction_at(context.get_time()), f)
        return f

    def _calc_thrust(self, context, output):
        output.SetFromVector(self._thrust_now(context))

    def _calc_wrench(self, context, output):
        output.SetFromVector(self._B_tau_f @ self._thrust_now(context))
