"""A primitive carried into another frame or onto another sensor.

**Frame change.** ``R (3, 3)`` rotates frame ``F`` into frame ``G`` (``x_G = R x_F``); the origin of
``G`` sits at ``p (3,)`` (in ``F`` coordinates, default 0). A wrench block ``[f; τ]`` of the
observations and a twist block ``[v; ω]`` of the actions transform as

    W = [[R, 0], [-R [p]×, R]]   (f_G = R f, τ_G = R (τ - p × f))
    V = [[R, -R [p]×], [0, R]]   (ω_G = R ω, v_G = R (v + ω × p))

so ``a = K s + b`` becomes ``K' = V K W⁻¹``, ``b' = V b``, ``Σ' = V Σ Vᵀ`` (with ``p = 0``:
``K' = blkdiag(R, R) K blkdiag(R, R)ᵀ``). A 3-channel block is a plain vector (``R``), the moment
arm does not apply to it. Either block may be absent (only the sensing or only the acting side is
in the frame). With delays the observation transform applies to every delay block.

**Sensor change.** A primitive on sensor ``A``'s raw counts ``z_A (p_A,)`` (one observation key or
slice) moves to sensor ``B`` through the calibrations ``w = C (z - z0)`` (``C (m, p)``, bias ``z0
(p,)``, e.g. :class:`calibration.Calibration`): on the load subspace the controller is
``K_F = K_A C_A⁺ (d_a, m)``, so ``K_B = K_F C_B``, ``b_B = b + K_A z0_A - K_F C_B z0_B`` (summed
over delay blocks), other observation channels untouched. Parts of ``K_A`` outside the load subspace
act only on gauge noise and are dropped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from primordial.exceptions import PrimordialError
from primordial.primitive import Primitive

__all__ = ["change_frame", "change_sensor", "wrench_transform", "twist_transform"]


def _skew(p: np.ndarray) -> np.ndarray:
    x, y, z = p
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _check_rotation(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-8) or (
            np.linalg.det(R) < 0):
        raise PrimordialError(
            f"R must be a proper 3x3 rotation (RᵀR = I, det 1); got {R.tolist()}."
        )
    return R


def wrench_transform(R: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """``W (6, 6)``: ``[f; τ]`` in ``F`` -> in ``G`` (rotation ``R``, new origin at ``p``)."""
    R = _check_rotation(R)
    P = _skew(np.zeros(3) if p is None else np.asarray(p, float))
    return np.block([[R, np.zeros((3, 3))], [-R @ P, R]])


def twist_transform(R: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """``V (6, 6)``: ``[v; ω]`` in ``F`` -> in ``G`` (rotation ``R``, new reference point ``p``)."""
    R = _check_rotation(R)
    P = _skew(np.zeros(3) if p is None else np.asarray(p, float))
    return np.block([[R, -R @ P], [np.zeros((3, 3)), R]])


def _block(prim: Primitive, where: Any, size: int, name: str) -> slice:
    """Column slice of an observation key (``str``) or an explicit slice within ``0..size``."""
    if isinstance(where, str):
        if prim.obs_keys is None or where not in prim.obs_keys:
            raise PrimordialError(
                f"{name}={where!r} is not an observation key of this primitive "
                f"(keys: {prim.obs_keys}); pass a slice instead."
            )
        j = prim.obs_keys.index(where)
        start = sum(prim.obs_dims[:j])
        return slice(start, start + prim.obs_dims[j])
    if isinstance(where, slice):
        start, stop, step = where.indices(size)
        if step != 1 or stop <= start:
            raise PrimordialError(f"{name}={where} must be a contiguous, non-empty slice.")
        return slice(start, stop)
    raise PrimordialError(f"{name} must be an observation key or a slice, got {where!r}.")


def _check_linear(prim: Primitive) -> None:
    """Frame and sensor changes act on ``φ`` linearly; hinges and traces of a feature map do
    not commute with them."""
    if getattr(prim, "feature_map", None) is not None:
        raise PrimordialError(
            "this primitive reads hinge/trace features (a FeatureMap), which a frame or sensor "
            "change cannot carry linearly; re-extract it from demonstrations in the new set-up."
        )


def _vector_transform(R: np.ndarray, n: int, p: np.ndarray | None, wrench: bool) -> np.ndarray:
    if n == 6:
        return wrench_transform(R, p) if wrench else twist_transform(R, p)
    if n == 3:
        return _check_rotation(R)
    raise PrimordialError(f"a frame block must have 3 or 6 channels, got {n}.")


def change_frame(
    prim: Primitive,
    R: np.ndarray,
    *,
    obs: str | slice | None = None,
    act: slice | None = None,
    moment_arm: np.ndarray | None = None,
) -> Primitive:
    """The primitive in frame ``G``: ``obs`` locates the wrench (or force) block of ``s`` by key
    or slice, ``act`` the twist (or velocity) block of ``a``; ``moment_arm`` = ``p``."""
    _check_linear(prim)
    if obs is None and act is None:
        raise PrimordialError("give obs= (the wrench block) and/or act= (the twist block).")
    T_s = np.eye(prim.d_s)
    if obs is not None:
        sl = _block(prim, obs, prim.d_s, "obs")
        T_s[sl, sl] = _vector_transform(R, sl.stop - sl.start, moment_arm, wrench=True)
    T_a = np.eye(prim.d_a)
    if act is not None:
        sl = _block(prim, act, prim.d_a, "act")
        T_a[sl, sl] = _vector_transform(R, sl.stop - sl.start, moment_arm, wrench=False)
    L = len(prim.lags)
    T_f = np.kron(np.eye(L), T_s)
    T_f_inv = np.kron(np.eye(L), np.linalg.inv(T_s))
    E = np.linalg.qr(T_f @ prim.excited_directions_.T)[0].T  # each direction e -> T_f e
    return Primitive(
        T_a @ prim.K_ @ T_f_inv, T_a @ prim.b_, T_a @ prim.residual_cov_ @ T_a.T,
        lags=prim.lags, obs_keys=prim.obs_keys, obs_dims=prim.obs_dims, d_s=prim.d_s,
        excited_directions=E, rank=prim.rank_, singular_values=prim.singular_values_,
        gap=prim.gap_, n_samples=prim.n_samples_, noise_std=prim.noise_std_,
    )


def _matrix_bias(cal: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        C = np.asarray(cal.matrix_, dtype=np.float64)
        z0 = np.asarray(cal.bias_, dtype=np.float64).reshape(-1)
    except AttributeError as exc:
        raise PrimordialError(
            f"{name} must be a calibration (matrix_ (m, p) and bias_ (p,)), e.g. "
            "calibration.Calibration.load(path)."
        ) from exc
    if C.ndim != 2 or z0.shape != (C.shape[1],):
        raise PrimordialError(f"{name}: matrix_ {C.shape} and bias_ {z0.shape} do not match.")
    return C, z0


def change_sensor(prim: Primitive, cal_a: Any, cal_b: Any, *, obs: str | slice) -> Primitive:
    """The primitive on sensor ``B``'s counts instead of ``A``'s (block ``obs``: key or slice).

    ``cal_a``/``cal_b``: calibrations of the two sensors with the same load axes (``m`` equal).
    """
    _check_linear(prim)
    C_a, z0_a = _matrix_bias(cal_a, "cal_a")
    C_b, z0_b = _matrix_bias(cal_b, "cal_b")
    sl = _block(prim, obs, prim.d_s, "obs")
    p_a = sl.stop - sl.start
    if C_a.shape[1] != p_a:
        raise PrimordialError(
            f"cal_a has {C_a.shape[1]} gauges but the observation block {obs!r} has {p_a}: "
            "pass sensor A's calibration and the block of its raw counts."
        )
    if C_a.shape[0] != C_b.shape[0]:
        raise PrimordialError(
            f"the calibrations give {C_a.shape[0]} and {C_b.shape[0]} load axes; both must "
            "measure the same loads (e.g. fx, fy, fz)."
        )
    p_b = C_b.shape[1]
    d_s_new = prim.d_s - p_a + p_b
    blocks, b = [], prim.b_.copy()
    C_a_pinv = np.linalg.pinv(C_a)
    for j in range(len(prim.lags)):
        Kj = prim.K_[:, j * prim.d_s:(j + 1) * prim.d_s]
        K_A = Kj[:, sl]
        K_F = K_A @ C_a_pinv
        b = b + K_A @ z0_a - K_F @ C_b @ z0_b
        blocks.append(np.concatenate([Kj[:, :sl.start], K_F @ C_b, Kj[:, sl.stop:]], axis=1))
    dims = prim.obs_dims
    if dims is not None:
        j = list(prim.obs_keys).index(obs) if isinstance(obs, str) else None
        if j is None:
            raise PrimordialError("with dict observations locate the sensor block by its key.")
        dims = tuple(p_b if i == j else d for i, d in enumerate(dims))
    # excited directions: the load part of each direction is re-expressed in B's gauges
    M = np.zeros((d_s_new, prim.d_s))
    M[:sl.start, :sl.start] = np.eye(sl.start)
    M[sl.start:sl.start + p_b, sl] = np.linalg.pinv(C_b) @ C_a
    M[sl.start + p_b:, sl.stop:] = np.eye(prim.d_s - sl.stop)
    M_f = np.kron(np.eye(len(prim.lags)), M)
    E = M_f @ prim.excited_directions_.T
    E = np.linalg.qr(E)[0].T
    return Primitive(
        np.concatenate(blocks, axis=1), b, prim.residual_cov_, lags=prim.lags,
        obs_keys=prim.obs_keys, obs_dims=dims, d_s=d_s_new, excited_directions=E,
        rank=prim.rank_, n_samples=prim.n_samples_,
    )
