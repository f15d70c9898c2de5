"""Current-driven fingers (paper: f_c = J_h K_m I): the hand's motor currents of each control step.

* Before contact (approach, preshape, closure) the synergy reference ``theta_ref`` is tracked by
  a joint-space position loop written as currents (`ks_cli.control.motor.position_loop_currents`).
* From contact on (touch: ``grip``, ``hold``, ``pour``) the regulator's desired fingertip forces
  (Eq. 11: the grip force target split over the opposition, thumb = target, each opposing finger
  its share) become currents through the calibrated force-to-current network
  (`ks_cli.control.motor.ForceToCurrentMLP`, the paper's Fig. 2c), inside the loop at the control
  rate. The analytic ``I = (J_h^T f) / (n K_m)`` (`currents_from_forces`) is the fallback
  without a network and the check beside it (`analytic_`): with a network the check runs on
  every ``check_every``-th force step (``checked_`` tells whether this step's ``analytic_`` is
  fresh); it does not enter the command, so sampling it leaves the control unchanged. The network's error enters the loop:
  the commanded forces are the desired ones plus an integral of the sensed *grip* force error
  (Eq. 11 regulates the internal, squeezing force), distributed over the pads as the desired
  forces are (thumb 1, each touching opposing pad 1/k). Integrating each pad's own error
  instead makes the fingers fight: when the opposing sides sense different forces, one
  integrator winds up and the other down, the commanded forces stop balancing and the
  imbalance pushes the object out of the pinch (the thumb slid off the grape and the index
  crushed it against the thumb's phalanx in the first current-driven trials). The integral runs
  only while the thumb and an opposing pad touch (sensed normal force above
  ``contact_threshold``): without contact it would wind up to the clamp and arrive as a force
  spike at the touch. ``force_error_`` (desired minus sensed normal force per pad, N) is what
  the episode reports.
* The joints of the fingers that do not grasp stay on the position loop; the grasping joints
  add a soft position loop (``impedance`` x the gains) about the reference posture on the
  object's surface (without the squeeze), which keeps the fingers from rolling around it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ks_cli.config import HandConfig
from ks_cli.control.grasp import grip_weights as default_grip_weights
from ks_cli.control.mapping import FINGER_ORDER
from ks_cli.control.motor import (
    MotorParams,
    currents_from_forces,
    position_loop,
    position_loop_currents,
    readings_to_palm,
)


class CurrentLaw:
    """Hand currents from the hand law's posture (position loop) or desired forces (network)."""

    def __init__(self, hand: HandConfig, params: MotorParams, grasp_idx: np.ndarray, *, kp: float, kv: float,
                 network: Any = None, integral_gain: float = 2.0, impedance: float = 0.5,
                 contact_threshold: float = 0.15, grip_weights: np.ndarray | None = None,
                 check_every: int = 10, hand_model: Any = None) -> None:
        from ks_cli.control.hand_model import GeneratedHandModel, grasp_actuators

        self.hand, self.params, self.kp, self.kv, self.network = hand, params, float(kp), float(kv), network
        self.grasp_idx = np.asarray(grasp_idx, dtype=int)
        # the hand's kinematics (`ks_cli.control.hand_model`): pad frames and the pad-point Jacobian
        self._model = hand_model if hand_model is not None else GeneratedHandModel(hand)
        self.force_joints = grasp_actuators(self._model, self.grasp_idx)
        self.ki = float(integral_gain)
        self.impedance = float(impedance)
        self.contact_threshold = float(contact_threshold)
        self.correction = np.zeros(len(self.grasp_idx))   # N per pad: grip_correction x the pads' shares
        self.grip_correction = 0.0                          # N of grip force, the integral of the grip error
        if grip_weights is None:   # the grip force of the grasp's fingers (`grasp.grip_weights`)
            grip_weights = default_grip_weights([FINGER_ORDER[int(i)] for i in self.grasp_idx])
        self.grip_weights = np.asarray(grip_weights, dtype=float)
        self.analytic_ = np.zeros(hand.n_joints)
        self.network_ = np.zeros(hand.n_joints)
        self.force_error_ = np.zeros(len(self.grasp_idx))
        self.check_every = max(int(check_every), 1)
        self.checked_ = False
        self._n_force = 0
        self.source = "network" if network is not None else "analytic"
        self._layers = None
        if network is not None and hasattr(network, "mlp_"):
            from scipy.special import expit  # scikit-learn's logistic

            m = network.mlp_
            self._layers = [(np.ascontiguousarray(W, dtype=float), np.ascontiguousarray(b, dtype=float))
                            for W, b in zip(m.coefs_, m.intercepts_)]
            # the network's standardisation of its input and output (the network's own arrays)
            self._scales = (network.x_mean_, network.x_scale_, network.y_scale_, network.y_mean_)
            self._act = {"tanh": np.tanh, "relu": lambda z: np.maximum(z, 0.0), "identity": lambda z: z,
                         "logistic": expit}[m.activation]

    def network_currents(self, features: np.ndarray) -> np.ndarray:
        """The network's currents (J,) for one feature row: its forward pass, ``network.predict``'s
        numbers without scikit-learn's per-call overhead in the loop. The affine layers are compiled
        (`_input_layer`, `_affine`, `_output_layer`: BLAS's gemv, the routine numpy's ``@`` calls); the
        activation between them is numpy's or SciPy's own, as scikit-learn's (numpy's vectorised
        ``tanh`` rounds differently from the C library's)."""
        net = self.network
        if self._layers is None:
            return np.asarray(net.predict(np.asarray(features, dtype=float).reshape(1, -1)), dtype=float)[0]
        layers = self._layers
        x = np.ascontiguousarray(features, dtype=float).ravel()
        x_mean, x_scale, y_scale, y_mean = self._scales
        W, b = layers[0]
        if len(layers) == 1:
            return _output_layer(_standardised(x, x_mean, x_scale), W, b, y_scale, y_mean)
        z = _input_layer(x, x_mean, x_scale, W, b)
        for W, b in layers[1:-1]:
            z = _affine(self._act(z), W, b)
        W, b = layers[-1]
        return _output_layer(self._act(z), W, b, y_scale, y_mean)

    def position(self, theta_ref: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        return position_loop_currents(theta_ref, theta, theta_dot, kp=self.kp, kv=self.kv, params=self.params)

    def desired_forces(self, grip_target: float, weights: np.ndarray,
                       sensed_normal: np.ndarray | None = None) -> np.ndarray:
        """Per-grasp-finger normal forces (n,) that make the grip force ``grip_target``: the thumb
        carries it, the opposing fingers share it equally - those that touch (sensed normal force
        above ``contact_threshold``) when ``sensed_normal`` is given and any opposing pad touches,
        so that the opposing side balances the thumb; a pad that does not touch gets 0 N and
        closes on its soft position loop."""
        n = len(self.grasp_idx)
        sensed = np.zeros(0) if sensed_normal is None else np.asarray(sensed_normal, dtype=float)
        if sensed_normal is not None and sensed.shape != (n,):
            raise ValueError(f"expected {n} sensed normal forces, got shape {sensed.shape}")
        out = np.empty(n)
        _desired_forces(float(grip_target), sensed, self.contact_threshold, out)
        return out

    def force(self, f_desired: np.ndarray, sensed_normal: np.ndarray, theta_ref: np.ndarray, theta: np.ndarray,
              theta_dot: np.ndarray, dt: float) -> np.ndarray:
        """Currents (J,) (A): the network (or analytic) currents of the commanded pad forces on the
        grasping fingers' joints, the position loop on the others."""
        n, J = len(self.grasp_idx), self.hand.n_joints
        f_des, sensed = np.asarray(f_desired, dtype=float), np.asarray(sensed_normal, dtype=float)
        theta_in = np.asarray(theta, dtype=float)
        if f_des.shape != (n,) or sensed.shape != (n,) or theta_in.shape != (J,):
            raise ValueError(f"expected {n} desired and {n} sensed forces and {J} joint angles, got shapes "
                             f"{f_des.shape}, {sensed.shape} and {theta_in.shape}")
        self.force_error_, self.correction, th = np.empty(n), np.empty(n), np.empty(J)
        feats = np.zeros(15 + J)   # calibration_features(readings, th)'s row: readings (5, 3) flat, then th
        self.grip_correction = _force_inputs(
            f_des, sensed, self.grip_weights, self.grip_correction, self.ki * dt, self.contact_threshold, theta_in,
            self.hand.lower, self.hand.upper, self.grasp_idx, self.force_error_, self.correction, th, feats)
        self.checked_ = self.network is None or self._n_force % self.check_every == 0
        self._n_force += 1
        if self.checked_:   # the fallback, or the check beside the network (module docstring)
            readings = feats[:15].reshape(5, 3)   # the commanded forces, pad frame: [normal, t1, t2]
            tips, jac = self._model.tip_frames_jacobian(th)   # one pass over the finger chains
            self.analytic_ = currents_from_forces(self.hand, th, readings_to_palm(self.hand, th, readings, frames=tips),
                                                  self.params, jacobian=jac)
        if self.network is not None:
            self.network_ = self.network_currents(feats)
            from_force = self.network_
        else:
            from_force = self.analytic_
        # the grasping joints: the force currents plus a soft position loop (``impedance`` x the
        # gains) about ``theta_ref``, the posture on the object's surface, that keeps the fingers
        # from rolling around the object while the forces squeeze it
        return _force_currents(np.asarray(theta_ref, dtype=float), theta_in, np.asarray(theta_dot, dtype=float),
                               self.kp, self.kv, self.params.torque_per_amp, from_force, self.force_joints,
                               self.impedance, self.params.current_limit)


@njit(cache=True)
def _desired_forces(grip_target: float, sensed: np.ndarray, threshold: float, out: np.ndarray) -> None:
    """`CurrentLaw.desired_forces` into ``out`` (n,): ``sensed`` (n,) the sensed normal forces, or
    empty (every opposing pad shares)."""
    n = out.shape[0]
    if n == 0:
        return
    touching = 0
    if sensed.shape[0] and n > 1:
        for i in range(1, n):
            if sensed[i] > threshold:
                touching += 1
    shares = touching if touching else n - 1
    each = grip_target / max(shares, 1)
    out[0] = grip_target
    for i in range(1, n):
        out[i] = each if (touching == 0 or sensed[i] > threshold) else 0.0


@njit(cache=True)
def _commanded_forces(f_des: np.ndarray, sensed: np.ndarray, w: np.ndarray, grip_correction: float, ki_dt: float,
                      threshold: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The commanded pad forces ``max(f_des + correction, 0)`` (n,), the correction (the grip
    error's integral, shared over the pads as the desired forces are) and the new integral (N).
    The integral runs only while the thumb and an opposing pad touch (anti-windup), within +-2 N."""
    n = f_des.shape[0]
    target, level = 0.0, 0.0
    for i in range(n):
        target += w[i] * f_des[i]
        level += w[i] * sensed[i]
    opposing = False
    for i in range(1, n):
        opposing = opposing or sensed[i] > threshold
    if n and sensed[0] > threshold and opposing:
        grip_correction = min(max(grip_correction + ki_dt * (target - level), -2.0), 2.0)
    correction = np.zeros(n)
    f_cmd = np.zeros(n)
    for i in range(n):
        if target > 1e-9:
            correction[i] = grip_correction * (f_des[i] / target)
        f_cmd[i] = max(f_des[i] + correction[i], 0.0)
    return f_cmd, correction, grip_correction


@njit(cache=True)
def _force_inputs(f_des: np.ndarray, sensed: np.ndarray, w: np.ndarray, grip_correction: float, ki_dt: float,
                  threshold: float, theta: np.ndarray, lower: np.ndarray, upper: np.ndarray, grasp_idx: np.ndarray,
                  force_error: np.ndarray, correction: np.ndarray, th: np.ndarray, feats: np.ndarray) -> float:
    """One `CurrentLaw.force` step's inputs, into the arrays given: the force error ``f_des - sensed``
    (n,), the correction (`_commanded_forces`), the joint angles clipped to their limits (J,) and the
    network's feature row (zeros in; out, the commanded normal forces of the grasping pads, the readings
    (5, 3) flat, then ``th``; `ks_cli.control.motor.calibration_features`). Returns the new grip-error
    integral (N)."""
    for i in range(f_des.shape[0]):
        force_error[i] = f_des[i] - sensed[i]
    fc, corr, grip_correction = _commanded_forces(f_des, sensed, w, grip_correction, ki_dt, threshold)
    for i in range(fc.shape[0]):
        correction[i] = corr[i]
        feats[3 * grasp_idx[i]] = fc[i]
    off = feats.shape[0] - th.shape[0]
    for j in range(th.shape[0]):
        v = theta[j]   # np.minimum(np.maximum(v, lower), upper), NaN kept
        if v < lower[j]:
            v = lower[j]
        if v > upper[j]:
            v = upper[j]
        th[j] = v
        feats[off + j] = v
    return grip_correction


@njit(cache=True)
def _force_currents(theta_ref: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, kp: float, kv: float,
                    torque_per_amp: float, from_force: np.ndarray, force_joints: np.ndarray, impedance: float,
                    limit: np.ndarray) -> np.ndarray:
    """The position loop's currents (`ks_cli.control.motor.position_loop_currents` about ``theta_ref``)
    with the force joints' replaced by ``force + impedance x position``, all clipped to the current
    limits (A)."""
    position = position_loop(theta_ref, theta, theta_dot, kp, kv, torque_per_amp, limit)
    out = position.copy()
    for j in force_joints:
        out[j] = from_force[j] + impedance * position[j]
    for j in range(out.shape[0]):
        out[j] = min(max(out[j], -limit[j]), limit[j])
    return out


@njit(cache=True)
def _standardised(x: np.ndarray, mean: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``(x - mean) / scale``: the network's standardised input."""
    z = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        z[i] = (x[i] - mean[i]) / scale[i]
    return z


@njit(cache=True)
def _input_layer(x: np.ndarray, mean: np.ndarray, scale: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The first layer's pre-activation ``((x - mean) / scale) @ W + b``."""
    return np.dot(_standardised(x, mean, scale), W) + b


@njit(cache=True)
def _affine(z: np.ndarray, W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A hidden layer's pre-activation ``z @ W + b``."""
    return np.dot(z, W) + b


@njit(cache=True)
def _output_layer(z: np.ndarray, W: np.ndarray, b: np.ndarray, y_scale: np.ndarray, y_mean: np.ndarray) -> np.ndarray:
    """The output layer ``z @ W + b``, back in amperes: ``* y_scale + y_mean``."""
    out = np.dot(z, W) + b
    for i in range(out.shape[0]):
        out[i] = out[i] * y_scale[i] + y_mean[i]
    return out
