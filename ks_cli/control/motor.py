"""Motor model: fingertip contact force <-> actuator current (paper Section II-D).

Physics (``f_c = J_h K_m I`` in the paper's shorthand)
------------------------------------------------------
Each hand actuator is a DC motor with torque constant ``K_m`` (N m/A) behind a gear of ratio
``n``: joint torque ``tau = n K_m I``. In static equilibrium the torques balance the contact
forces the pads exert, ``tau = sum_f J_f^T f_f`` with ``J_f`` (3, J) the pad-point Jacobian of
finger ``f`` (`ks_cli.control.kinematics.fingertip_jacobian`, distal coupling included). So

    I = (sum_f J_f^T f_f) / (n K_m)                 (`currents_from_forces`)
    f_f = pinv(J_f^T) n K_m I   (minimal norm)       (`forces_from_currents`)

The numbers (``motor_constant``, ``gear_ratio``, ``current_max`` per actuator) come from
``hand.toml`` ``[actuation]``; the simulated motors (``ks_cli.sim.robot``) use the same.

Learned map (the paper's neural network)
----------------------------------------
`ks_cli.sim.motor_calibration.generate_calibration` presses every finger of the simulated,
current-driven hand against obstacles at random postures, orientations and squeezes and records
the 3-axis tactile readings, the joint angles and the motor currents (`CalibrationData`).
`ForceToCurrentMLP` (scikit-learn ``MLPRegressor``, seeded) learns ``[tactile readings (5 x 3),
theta (J)] -> currents (J)``; its weights and scalers round-trip exactly through
`ForceToCurrentMLP.to_params` / `from_params` (stored by ``ks_cli.io.motor_model``).

This module is numpy / scikit-learn only: it knows nothing of MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numba import njit

from ks_cli.config import HandConfig
from ks_cli.control.kinematics import fingertip_frames, fingertip_jacobian, hand_geometry
from ks_cli.errors import KsError


@dataclass(frozen=True)
class MotorParams:
    """Motor constant ``K_m`` (N m/A), gear ratio ``n`` and the current limit (A) of each actuator.

    ``current_max`` is a tuple, one value per actuator in ``hand.joints`` order.
    """

    motor_constant: float
    gear_ratio: float
    current_max: tuple[float, ...]

    @property
    def torque_per_amp(self) -> float:
        """Joint torque per ampere ``n K_m`` (N m/A)."""
        return self.gear_ratio * self.motor_constant

    @cached_property
    def current_limit(self) -> np.ndarray:
        """Current limits (J,) (A) (read-only; built once)."""
        limit = np.asarray(self.current_max, dtype=float)
        limit.setflags(write=False)
        return limit

    @property
    def torque_max(self) -> np.ndarray:
        """Torque limits (J,) ``n K_m I_max`` (N m)."""
        return self.torque_per_amp * self.current_limit

    def to_dict(self) -> dict[str, Any]:
        return {"motor_constant": self.motor_constant, "gear_ratio": self.gear_ratio,
                "current_max": [float(c) for c in self.current_max]}


def current_limits(value: Any, n_joints: int) -> tuple[float, ...]:
    """``current_max`` as a tuple of ``n_joints`` floats: one number applies to every actuator.

    Raises ValueError when it is neither one number nor ``n_joints`` numbers.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.ndim != 1 or arr.size not in (1, n_joints):
        raise ValueError(f"current_max must be one number or {n_joints}, got {arr.size}")
    return tuple(float(c) for c in np.broadcast_to(arr, (n_joints,)))


def motor_params(hand: HandConfig) -> MotorParams:
    """`MotorParams` from ``hand.toml`` ``[actuation]`` (parsed and range-checked by `load_hand`;
    a `KsError` naming the file when the hand config has no ``[actuation]``)."""
    act = hand.need("actuation", "the motor model")
    return MotorParams(act.motor_constant, act.gear_ratio, act.current_max)


def fingertip_force_max(hand: HandConfig) -> np.ndarray:
    """Published peak pad-normal forces (5,) (N) of thumb, index, middle, ring, little from
    ``[actuation] fingertip_force_max`` (the figures the current limits are set to reach)."""
    f = hand.need("actuation", "the peak fingertip forces").fingertip_force_max
    if f is None:
        raise KsError("hand config lacks the key [actuation] fingertip_force_max", hand.source)
    return np.asarray(f, dtype=float)


def peak_fingertip_forces(hand: HandConfig, theta: np.ndarray, params: MotorParams | None = None) -> np.ndarray:
    """Pad-normal force (5,) (N) each finger exerts at posture ``theta`` with its flexing actuator at
    its current limit: ``n K_m I_max / (n_f . J_f)`` (the thumb through ``thumb_flexion``).

    The static balance ``tau = J_f^T f`` for a force along the pad normal ``n_f``; a finger
    pressing a surface normal to its pad reaches this force before its motor saturates.
    """
    params = params or motor_params(hand)
    geom = hand_geometry(hand)
    J = fingertip_jacobian(hand, theta, geom)
    normals = fingertip_frames(hand, theta, geom)[:, :3, 2]
    tau = params.torque_max
    out = np.zeros(5)
    for f, acts in enumerate(finger_actuators(hand)):
        a = int(acts[-1])  # the flexing actuator (thumb: thumb_flexion; fingers: their only one)
        lever = abs(float(normals[f] @ J[f][:, a]))
        out[f] = tau[a] / lever if lever > 1e-9 else np.inf
    return out


def torques_to_currents(tau: np.ndarray, params: MotorParams) -> np.ndarray:
    """Currents (A) drawn for joint torques ``tau`` (N m): ``I = tau / (n K_m)``."""
    return np.asarray(tau, dtype=float) / params.torque_per_amp


def currents_to_torques(current: np.ndarray, params: MotorParams) -> np.ndarray:
    """Joint torques (N m) of currents (A): ``tau = n K_m I``."""
    return np.asarray(current, dtype=float) * params.torque_per_amp


@njit(cache=True)
def position_loop(theta_ref: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, kp: float, kv: float,
                  torque_per_amp: float, limit: np.ndarray) -> np.ndarray:
    """`position_loop_currents` of float arrays (the force loop's call inside its kernel)."""
    out = np.empty(theta.shape[0])
    for j in range(theta.shape[0]):
        out[j] = min(max((kp * (theta_ref[j] - theta[j]) - kv * theta_dot[j]) / torque_per_amp, -limit[j]), limit[j])
    return out


def position_loop_currents(theta_ref: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, *, kp: float,
                           kv: float, params: MotorParams) -> np.ndarray:
    """Joint-space position loop on current-driven motors: ``I = (kp (theta_ref - theta) - kv
    theta_dot) / (n K_m)``, clipped to ``|I| <= I_max`` (A, shape (J,)).

    ``kp`` (N m/rad) and ``kv`` (N m s/rad) are joint-space gains (``hand.toml`` ``[servo]``);
    with them a current-driven hand tracks a posture as the position servos do.
    """
    return position_loop(np.asarray(theta_ref, dtype=float), np.asarray(theta, dtype=float),
                         np.asarray(theta_dot, dtype=float), float(kp), float(kv), params.torque_per_amp,
                         params.current_limit)


def finger_actuators(hand: HandConfig) -> list[np.ndarray]:
    """Indices into ``hand.joints`` of the actuators moving each finger (thumb: rotation, flexion)."""
    geom = hand_geometry(hand)
    return [np.array(sorted({link.actuator for link in chain})) for chain in geom.chains]


def readings_to_palm(hand: HandConfig, theta: np.ndarray, readings: np.ndarray, *,
                     frames: np.ndarray | None = None) -> np.ndarray:
    """Tactile readings ``[normal, t1, t2]`` (5, 3) in the pad frames -> forces (5, 3) in the palm
    frame (the force each pad exerts; see `ks_cli.sim.tactile`). ``frames``: the pad frames
    (5, 4, 4) at ``theta`` when the caller has them (`fingertip_frames`)."""
    R = (fingertip_frames(hand, theta) if frames is None else frames)[:, :3, :3]
    local = np.asarray(readings, dtype=float)[:, [1, 2, 0]]
    return np.einsum("fij,fj->fi", R, local)


def currents_from_forces(hand: HandConfig, theta: np.ndarray, forces_palm: np.ndarray,
                         params: MotorParams | None = None, *, jacobian: np.ndarray | None = None) -> np.ndarray:
    """Static currents (J,) (A) that balance pad forces (5, 3) (palm frame, N) at posture theta.
    ``jacobian``: `fingertip_jacobian` at ``theta`` when the caller has it."""
    params = params or motor_params(hand)
    J = fingertip_jacobian(hand, theta) if jacobian is None else jacobian
    tau = np.einsum("fij,fi->j", J, np.asarray(forces_palm, dtype=float))
    return torques_to_currents(tau, params)


def forces_from_currents(hand: HandConfig, theta: np.ndarray, current: np.ndarray,
                         params: MotorParams | None = None) -> np.ndarray:
    """Minimal-norm pad forces (5, 3) (palm frame, N) produced by the currents (J,) (A).

    Each finger's actuators ``a_f`` give ``tau[a_f] = J_f[:, a_f]^T f_f``; ``f_f`` is the
    minimal-norm solution (``pinv``). This is the paper's ``f_c = J_h K_m I``.
    """
    params = params or motor_params(hand)
    tau = currents_to_torques(current, params)
    J = fingertip_jacobian(hand, theta)
    out = np.zeros((5, 3))
    for f, acts in enumerate(finger_actuators(hand)):
        Jf = J[f][:, acts]  # (3, a)
        out[f] = np.linalg.pinv(Jf.T) @ tau[acts]
    return out


# ------------------------------------------------------------------------------ calibration
@dataclass
class CalibrationData:
    """Simulated calibration set.

    readings : (n, 5, 3) tactile readings [normal, t1, t2] (N), with sensor noise.
    theta : (n, J) joint angles (rad).  current : (n, J) actuator currents (A).
    true_readings : (n, 5, 3) the same without noise.
    """

    readings: np.ndarray
    theta: np.ndarray
    current: np.ndarray
    true_readings: np.ndarray

    @property
    def features(self) -> np.ndarray:
        """MLP inputs (n, 15 + J)."""
        return calibration_features(self.readings, self.theta)


def calibration_features(readings: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Stack readings (n, 5, 3) (or (5, 3)) and joint angles (n, J) (or (J,)) into (n, 15 + J)."""
    r = np.asarray(readings, dtype=float)
    t = np.asarray(theta, dtype=float)
    if r.ndim == 2:
        r, t = r[None], t[None]
    if r.shape[1:] != (5, 3) or t.ndim != 2 or t.shape[0] != r.shape[0]:
        raise ValueError(f"expected readings (n, 5, 3) and theta (n, J), got {r.shape} and {t.shape}")
    return np.hstack([r.reshape(r.shape[0], 15), t])


# -------------------------------------------------------------------------------------- MLP
class ForceToCurrentMLP:
    """Tactile force (+ posture) -> motor currents, a seeded scikit-learn ``MLPRegressor``.

    Parameters
    ----------
    hidden_layer_sizes : tuple of int
    activation : ``"tanh"`` | ``"relu"`` | ``"logistic"``
    alpha : L2 penalty (on standardised data; 1.0 keeps 64 tanh units from over-fitting 400
        samples).
    max_iter : L-BFGS iterations.
    seed : weight initialisation seed.

    Attributes (after `fit`)
    ------------------------
    mlp_ : the fitted ``MLPRegressor``.
    x_mean_, x_scale_ : (n_features,) input standardisation.
    y_mean_, y_scale_ : (n_outputs,) output standardisation.
    train_rmse_, val_rmse_ : (n_outputs,) RMS error (A) on the training / held-out samples.
    val_r2_ : float, coefficient of determination on the held-out samples.
    """

    def __init__(self, hidden_layer_sizes: tuple[int, ...] = (64,), *, activation: str = "tanh",
                 alpha: float = 1.0, max_iter: int = 500, seed: int = 0) -> None:
        self.hidden_layer_sizes = tuple(int(h) for h in hidden_layer_sizes)
        self.activation = activation
        self.alpha = alpha
        self.max_iter = max_iter
        self.seed = seed

    def _new_mlp(self) -> Any:
        from sklearn.neural_network import MLPRegressor

        return MLPRegressor(hidden_layer_sizes=self.hidden_layer_sizes, activation=self.activation, solver="lbfgs",
                            alpha=self.alpha, max_iter=self.max_iter, random_state=self.seed)

    def fit(self, X: np.ndarray, y: np.ndarray, *, validation_fraction: float = 0.2) -> ForceToCurrentMLP:
        """Fit on features X (n, d) -> currents y (n, J); hold out a seeded fraction to report
        ``val_rmse_`` / ``val_r2_``, then refit on everything.
        """
        import warnings

        from sklearn.exceptions import ConvergenceWarning

        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float)
        if X.ndim != 2 or y.ndim != 2 or X.shape[0] != y.shape[0]:
            raise ValueError(f"expected X (n, d) and y (n, J) with the same n, got {X.shape} and {y.shape}")
        if X.shape[0] < 10:
            raise ValueError(f"expected at least 10 calibration samples, got {X.shape[0]}")
        rng = np.random.default_rng(self.seed)
        idx = rng.permutation(X.shape[0])
        n_val = int(round(validation_fraction * X.shape[0]))
        val, tr = idx[:n_val], idx[n_val:]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            if n_val > 0:
                self._fit_all(X[tr], y[tr])
                pv = self.predict(X[val])
                self.val_rmse_ = np.sqrt(np.mean((pv - y[val]) ** 2, axis=0))
                ss = np.sum((y[val] - y[val].mean(axis=0)) ** 2)
                self.val_r2_ = float(1.0 - np.sum((pv - y[val]) ** 2) / ss) if ss > 0 else float("nan")
            self._fit_all(X, y)
        self.train_rmse_ = np.sqrt(np.mean((self.predict(X) - y) ** 2, axis=0))
        if n_val == 0:
            self.val_rmse_ = self.train_rmse_.copy()
            self.val_r2_ = float("nan")
        return self

    def _fit_all(self, X: np.ndarray, y: np.ndarray) -> None:
        self.x_mean_ = X.mean(axis=0)
        self.x_scale_ = np.where(X.std(axis=0) > 1e-12, X.std(axis=0), 1.0)
        self.y_mean_ = y.mean(axis=0)
        self.y_scale_ = np.where(y.std(axis=0) > 1e-12, y.std(axis=0), 1.0)
        self.mlp_ = self._new_mlp().fit((X - self.x_mean_) / self.x_scale_, (y - self.y_mean_) / self.y_scale_)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Currents (n, J) (A) for features X (n, d) (see `calibration_features`)."""
        if not hasattr(self, "mlp_"):
            raise RuntimeError("ForceToCurrentMLP is not fitted yet; call fit first")
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.x_mean_.size:
            raise ValueError(f"expected {self.x_mean_.size} features, got {X.shape[1]}")
        out = self.mlp_.predict((X - self.x_mean_) / self.x_scale_)
        return out.reshape(X.shape[0], -1) * self.y_scale_ + self.y_mean_

    def to_params(self) -> dict[str, Any]:
        """Everything needed to rebuild the fitted model: arrays and plain values."""
        if not hasattr(self, "mlp_"):
            raise RuntimeError("ForceToCurrentMLP is not fitted yet; call fit first")
        p: dict[str, Any] = {
            "hidden_layer_sizes": np.array(self.hidden_layer_sizes, dtype=int),
            "activation": self.activation,
            "alpha": float(self.alpha),
            "max_iter": int(self.max_iter),
            "seed": int(self.seed),
            "x_mean": self.x_mean_, "x_scale": self.x_scale_, "y_mean": self.y_mean_, "y_scale": self.y_scale_,
            "train_rmse": self.train_rmse_, "val_rmse": self.val_rmse_, "val_r2": float(self.val_r2_),
            "n_layers": len(self.mlp_.coefs_),
        }
        for i, (W, b) in enumerate(zip(self.mlp_.coefs_, self.mlp_.intercepts_)):
            p[f"coef_{i}"] = np.asarray(W)
            p[f"intercept_{i}"] = np.asarray(b)
        return p

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> ForceToCurrentMLP:
        """Rebuild a fitted model from `to_params` output (predictions are bit-identical)."""
        try:
            self = cls(tuple(np.atleast_1d(p["hidden_layer_sizes"]).astype(int)), activation=str(p["activation"]),
                       alpha=float(p["alpha"]), max_iter=int(p["max_iter"]), seed=int(p["seed"]))
            n_layers = int(p["n_layers"])
            coefs = [np.asarray(p[f"coef_{i}"], dtype=float) for i in range(n_layers)]
            inter = [np.asarray(p[f"intercept_{i}"], dtype=float) for i in range(n_layers)]
            self.x_mean_ = np.asarray(p["x_mean"], dtype=float)
            self.x_scale_ = np.asarray(p["x_scale"], dtype=float)
            self.y_mean_ = np.asarray(p["y_mean"], dtype=float)
            self.y_scale_ = np.asarray(p["y_scale"], dtype=float)
            self.train_rmse_ = np.asarray(p["train_rmse"], dtype=float)
            self.val_rmse_ = np.asarray(p["val_rmse"], dtype=float)
            self.val_r2_ = float(p["val_r2"])
        except KeyError as exc:
            raise KsError(f"motor model parameters lack {exc.args[0]!r}") from None
        if coefs[0].shape[0] != self.x_mean_.size or coefs[-1].shape[1] != self.y_mean_.size:
            raise KsError("motor model weights do not match its scalers")
        mlp = self._new_mlp()
        mlp.coefs_ = coefs
        mlp.intercepts_ = inter
        mlp.n_layers_ = n_layers + 1
        mlp.n_outputs_ = coefs[-1].shape[1]
        mlp.n_features_in_ = coefs[0].shape[0]
        mlp.out_activation_ = "identity"
        mlp.n_iter_ = 0
        self.mlp_ = mlp
        return self
