"""Where the pan-tilt points the scanner: at where the arm is going next.

The policy (a simple one, as the issue allows): aim the camera's optical axis (z of the
``scanner_camera`` frame) at the end-effector's position ``horizon_s`` ahead on the path
being executed, or at the goal's end-effector position while the arm holds or plans; the
scanner's laser sweeps about that line, so the space the arm is about to enter is mapped
first. :func:`aim` solves the two angles by Gauss-Newton on Drake's kinematics, from the
present ones, within the joints' limits.
"""

import numpy as np

from uvms.plant import GANTRY_JOINTS


class PanTiltAim:
    """``aim(q_full, p_W)``: pan and tilt (rad) pointing the camera at p_W (m, W), the
    rest of the configuration q_full (10, the plant's order) as it is."""

    def __init__(self, plant, instance):
        self.plant = plant
        self.ctx = plant.CreateDefaultContext()
        self.camera = plant.GetFrameByName("scanner_camera", instance)
        self._idx = [plant.GetJointByName(n, instance).position_start() for n in GANTRY_JOINTS[8:]]
        self._lo = plant.GetPositionLowerLimits()[self._idx]
        self._hi = plant.GetPositionUpperLimits()[self._idx]

    def _error(self, q, p_W) -> np.ndarray:
        """The target's unit direction in the camera frame less the optical axis (zero
        only when the target is on the axis, in front)."""
        self.plant.SetPositions(self.ctx, q)
        X_WC = self.camera.CalcPoseInWorld(self.ctx)
        d = X_WC.inverse().multiply(np.asarray(p_W, float))
        return d / max(np.linalg.norm(d), 1e-9) - np.array([0.0, 0.0, 1.0])

    def aim(self, q_full, p_W, iterations: int = 12) -> np.ndarray:
        """From the present angles and from the pan turned half round with the tilt
        mirrored (a target behind needs it when the tilt would reach its limit): the one
        that points better."""
        q = np.array(q_full, float)
        x0 = q[self._idx].copy()
        pan = (x0[0] + 2 * np.pi) % (2 * np.pi) - np.pi  # x0[0] + pi, wrapped
        best = None
        for start in (x0, np.array([pan, -x0[1]])):
            x = self._solve(q, np.clip(start, self._lo, self._hi), p_W, iterations)
            q[self._idx] = x
            e = float(np.linalg.norm(self._error(q, p_W)))
            if best is None or e < best[0] - 1e-6:
                best = (e, x)
        return best[1]

    def _solve(self, q, x, p_W, iterations):
        for _ in range(iterations):
            q[self._idx] = x
            e = self._error(q, p_W)
            if np.linalg.norm(e) < 1e-4:
                break
            J = np.zeros((3, 2))
            for j in range(2):
                dq = q.copy()
                dq[self._idx[j]] += 1e-5
                J[:, j] = (self._error(dq, p_W) - e) / 1e-5
            step = np.linalg.lstsq(J, -e, rcond=1e-6)[0]
            x = np.clip(x + np.clip(step, -0.5, 0.5), self._lo, self._hi)
        return x
