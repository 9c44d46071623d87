"""Model-free primitives of the Rao-Blackwellised particle filter: Kalman predict / condition of one
linear-Gaussian state (dynamax ``linear_gaussian_ssm`` style), the batched position update, the
effective sample size and systematic resampling (also into slots kept for new particles). Nothing here knows what the state is; ``belief``
holds the pedestrian model.
"""

from __future__ import annotations

import math

from typing import NamedTuple

import jax
import jax.numpy as jnp

_LOG_2PI = math.log(2.0 * math.pi)
_JITTER = 1e-6  # [m^2] added to the diagonal after each correction: keeps float32 covariances PD


def kalman_predict(mean, cov, F, u, Q):
    """mean (D,), cov (D, D) -> N(F mean + u, F cov F^T + Q)."""
    return F @ mean + u, F @ cov @ F.T + Q


def kalman_condition(mean, cov, y, H, R):
    """Condition N(mean, cov) on y = H s + v, v ~ N(0, R). Joseph form, symmetrised.

    Shapes: mean (D,), cov (D, D), y (M,), H (M, D), R (M, M). Returns (mean, cov, log N(y; H mean, S)).
    """
    S = H @ cov @ H.T + R
    L = jnp.linalg.cholesky(S)
    r = y - H @ mean
    PHt = cov @ H.T
    K = jax.scipy.linalg.cho_solve((L, True), PHt.T).T  # P H^T S^-1
    I_KH = jnp.eye(mean.shape[0], dtype=cov.dtype) - K @ H
    cov_new = I_KH @ cov @ I_KH.T + K @ R @ K.T
    cov_new = 0.5 * (cov_new + cov_new.T)
    alpha = jax.scipy.linalg.solve_triangular(L, r, lower=True)
    ll = -0.5 * (alpha @ alpha) - jnp.sum(jnp.log(jnp.diagonal(L))) - 0.5 * y.shape[0] * _LOG_2PI
    return mean + K @ r, cov_new, ll


class Conditioned(NamedTuple):
    """States conditioned on one position measurement, and how well each explains it."""

    mean: jax.Array  # (N, 4)
    cov: jax.Array  # (N, 4, 4)
    log_lik: jax.Array  # (N,) log N(y; H mean, S)
    maha: jax.Array  # (N,) squared Mahalanobis distance of the innovation


def condition_on_position(mean, cov, y, R) -> Conditioned:
    """``kalman_condition`` of (x, y, vx, vy) states on their position (H = [I2, 0]), with the 2 x 2 solve
    written out (fast under vmap on a CPU).

    Batched: mean (N, 4), cov (N, 4, 4), y (2,), R (2, 2).
    """
    PHt = cov[:, :, :2]  # (N, 4, 2)
    S = PHt[:, :2] + R
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    S_inv = jnp.stack([jnp.stack([S[:, 1, 1], -S[:, 0, 1]], -1), jnp.stack([-S[:, 1, 0], S[:, 0, 0]], -1)], -2)
    S_inv = S_inv / det[:, None, None]
    r = y - mean[:, :2]
    K = PHt @ S_inv  # (N, 4, 2)
    KH = jnp.concatenate([K, jnp.zeros_like(K)], axis=-1)  # (N, 4, 4)
    I_KH = jnp.eye(4, dtype=cov.dtype) - KH
    cov_new = I_KH @ cov @ jnp.swapaxes(I_KH, -1, -2) + K @ R @ jnp.swapaxes(K, -1, -2)
    cov_new = 0.5 * (cov_new + jnp.swapaxes(cov_new, -1, -2)) + _JITTER * jnp.eye(4, dtype=cov.dtype)
    maha = jnp.einsum("ni,nij,nj->n", r, S_inv, r)
    ll = -0.5 * (maha + jnp.log(det)) - _LOG_2PI
    return Conditioned(mean + jnp.einsum("nij,nj->ni", K, r), cov_new, ll, maha)


def effective_sample_size(log_w):
    """1 / sum w^2 of normalised log-weights (N,) (logsumexp(log_w) == 0)."""
    return jnp.exp(-jax.nn.logsumexp(2.0 * log_w))


def systematic_resample(key, log_w, num: int | None = None):
    """Systematic resampling: ``num`` (default N) indices into log_w (N,); particle j gets floor or
    ceil of num * w_j copies, and E[copies] = num * w_j exactly. Weights need not be normalised."""
    return systematic_indices(jax.random.uniform(key), log_w, num)


def systematic_indices(u0, log_w, num: int | None = None):
    """``systematic_resample`` given its one U(0, 1) offset ``u0`` (scalar)."""
    n = log_w.shape[0]
    num = n if num is None else num
    w = jax.nn.softmax(log_w)
    cdf = jnp.cumsum(w)
    cdf = cdf / cdf[-1]
    pos = (jnp.arange(num, dtype=cdf.dtype) + u0) / num
    idx = jnp.searchsorted(cdf, pos, side="right", method="compare_all" if n * num <= 128 * 128 else "scan")
    return jnp.minimum(idx, n - 1)


def indices_with_births(u0, log_w, n_b: int, log_old, log_birth, use_birth):
    """Systematic resampling that keeps the last n_b (static) slots for new particles when ``use_birth``.

    log_w (N,) normalised log-weights of the old particles; log_old, log_birth (scalars) the log
    evidence of the observation under the old particles and under a birth. With births, the first
    N - n_b slots are resampled from the old particles with total mass P(old | o) and the last n_b get
    P(birth | o); without, all N slots are resampled with equal weights.
    Returns (indices (N,) into log_w (the birth slots point at 0), log-weights (N,))."""
    n = log_w.shape[0]
    idx = systematic_indices(u0, log_w)
    log_w_res = jnp.full((n,), -math.log(n), jnp.float32)
    if n_b == 0:
        return idx, log_w_res
    log_total = jnp.logaddexp(log_old, log_birth)
    idx = jnp.where(use_birth, jnp.pad(systematic_indices(u0, log_w, n - n_b), (0, n_b)), idx)
    log_w_births = jnp.concatenate([
        jnp.full((n - n_b,), -math.log(n - n_b)) + log_old - log_total,
        jnp.full((n_b,), -math.log(n_b)) + log_birth - log_total,
    ])  # fmt: skip
    return idx, jnp.where(use_birth, log_w_births - jax.nn.logsumexp(log_w_births), log_w_res)
